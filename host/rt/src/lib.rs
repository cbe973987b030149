//! # The real-time loop over iceoryx2
//!
//! Two processes share joint state and torque commands through iceoryx2 shared memory:
//!
//! * the **bus-cycle process** (`modrob bus`, [`bus_cycle`]) owns the arm side ([`arm_side::ArmSide`]:
//!   the CANopen arm over SYNC/PDO, [`canopen_arm::CanopenArm`], on SocketCAN,
//!   socketcand or the in-process simulated bus; or the simulated plant alone, `modrob_lab::plant_arm::SimPlantArm`). Paced against
//!   absolute deadlines, each cycle it applies the command answering the previous state (or
//!   holds, or brakes), advances the arm one period, publishes the new [`JointState`] and
//!   wakes the controller; it publishes the records of the active model on the model service
//!   ([`payload::ArmModel`]);
//! * the **controller process** (`modrob control`, [`control_loop`]) sleeps on the wake event,
//!   computes the control law from the synthesized model (of a characterization file, or of
//!   the records the bus process publishes) (preallocated, no allocation per
//!   cycle) and publishes a [`TorqueCommand`] that names the state it answers.
//!
//! One controller owns an arm at a time ([`owner`]): it claims the arm before commanding it, a
//! second controller is refused with the owner named, and the bus takes torque commands and
//! enable requests only from the owner's publishers (any other publisher's samples are
//! dropped, counted and reported); ownership passes only when the owner's node exits or is
//! found dead. A command that is late, stale or absent for `max_missed` cycles puts the arm
//! into safe stop (zero torque + brake) until an explicit enable ([`gate::CommandGate`]); so does
//! a joint beyond its record's position or velocity limit ([`limits::LimitMonitor`]). Each side
//! detects a dead peer (iceoryx2 dead-node detection) and removes its stale resources.
//!
//! Payloads: [`payload`]; service names and ports: [`services`]; pacing: [`clock`];
//! `--rt` settings: [`realtime`]; log lines that survive a closed stdout/stderr: [`output`]. The
//! in-process reference run is `modrob_lab::inprocess` (it needs the simulated plant).

pub mod arm_side;
pub mod bus_cycle;
pub mod canopen_arm;
pub mod clock;
pub mod control_loop;
pub mod gate;
pub mod histogram;
pub mod limits;
pub mod output;
pub mod owner;
pub mod payload;
pub mod realtime;
pub mod services;

pub use payload::{ArmEvent, ArmState, ArmStatus, JointState, MAX_JOINTS, TorqueCommand};

/// FNV-1a 64 over the postcard encoding of every record, in chain order: the identity of an
/// assembly's model shared by the bus and the controller ([`ArmStatus::model_hash`]).
pub fn model_hash(records: &[protocol::record::ModuleRecord]) -> anyhow::Result<u64> {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (i, r) in records.iter().enumerate() {
        let bytes = postcard::to_allocvec(r).map_err(|e| {
            anyhow::anyhow!("encoding record {i} (serial {}): {e}", r.identity.serial)
        })?;
        for b in bytes {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    Ok(h)
}
