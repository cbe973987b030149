//! # modrob — the command line on top of the host crates
//!
//! One file per subcommand in [`cli`]. The logic lives in the layers below: `modrob-records`
//! (characterization files → records), `modrob-model` (synthesis, dynamics, controllers),
//! `modrob-canopen` (CANopen master, bus backends), `modrob-update` (firmware update over CAN),
//! `modrob-rt` (the iceoryx2 real-time loop) and `modrob-lab` (experiments, the simulated bus and
//! plant, the swarm campaign) — README "Crates".

pub mod cli;
pub mod foxglove;

pub use modrob_rt::{errln, outln};
