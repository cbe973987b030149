//! `modrob bench …`: benchmarks that print measured figures (never asserted in tests).

use clap::Subcommand;
use std::process::ExitCode;

pub mod commission;
pub mod control;
pub mod dynamics;
pub mod loop_;
pub mod sim;
pub mod swarm;
pub mod update;

#[derive(Debug, Subcommand)]
pub enum BenchCmd {
    /// Commissioning an assembly on the simulated bus: bus time vs lower bound, host CPU.
    Commission(commission::BenchCommissionArgs),
    /// ns per call of the dynamics algorithms.
    Dynamics(dynamics::BenchDynamicsArgs),
    /// Speed of the simulated assembly at 1 kHz CST cycles, × real time.
    Sim(sim::BenchSimArgs),
    /// The two-process real-time loop over iceoryx2 (round trip, jitter, misses, CPU).
    Loop(loop_::BenchLoopArgs),
    /// ns per control cycle of each law; simulated s per wall s of the direct plant mode.
    Control(control::BenchControlArgs),
    /// The seeded swarm campaign (faults + hostile node + invariant checker): outcome table.
    Swarm(swarm::BenchSwarmArgs),
    /// Bus time of a firmware update over CAN (block download to 0x1F50) vs its bound.
    Update(update::BenchUpdateArgs),
}

pub fn run(cmd: BenchCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCmd::Commission(a) => commission::run(a),
        BenchCmd::Dynamics(a) => dynamics::run(a),
        BenchCmd::Sim(a) => sim::run(a),
        BenchCmd::Loop(a) => loop_::run(a),
        BenchCmd::Control(a) => control::run(a),
        BenchCmd::Swarm(a) => swarm::run(a),
        BenchCmd::Update(a) => update::run(a),
    }
}
