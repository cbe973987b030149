//! The arm side of the bus cycle: what `modrob bus` drives once per period.
//!
//! [`ArmSide`] is the seam between the bus-cycle loop and the hardware: the physics plant alone
//! (`modrob_lab::plant_arm::SimPlantArm`, in-process, `--bus sim-plant:FILE.toml#ASSEMBLY`), or
//! the CANopen master over a [`modrob_canopen::bus::CanBus`] ([`crate::canopen_arm::CanopenArm`]):
//! the in-process simulated bus with the firmware of every module and the plant (`sim:FILE.toml#ASSEMBLY`),
//! SocketCAN (`socketcan:IFACE`) or socketcand (`socketcand:HOST:PORT/CHANNEL`, e.g. `modrob
//! sim --socketcand`).

use std::path::PathBuf;

use anyhow::{Context, bail};

use super::gate::Actuation;
use super::payload::{ArmHealth, JointState};
use modrob_canopen::bus::BusAddr;

/// Where the bus-cycle process finds its arm (`--bus`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BusSpec {
    /// `sim-plant:FILE.toml#ASSEMBLY`: the physics plant of an assembly of a characterization
    /// file, in-process, no CAN bus (the fastest arm side; for the loop's own figures).
    SimPlant {
        /// Characterization file.
        file: PathBuf,
        /// Assembly name in it.
        assembly: String,
    },
    /// A CAN bus address (`sim:`, `socketcan:`, `socketcand:` — [`BusAddr`]): the arm is
    /// commissioned over it and driven by the cyclic CANopen master.
    Can(BusAddr),
}

impl BusSpec {
    /// Parses a `--bus` value.
    pub fn parse(s: &str) -> anyhow::Result<BusSpec> {
        if let Some(rest) = s.strip_prefix("sim-plant:") {
            let (file, assembly) = rest.rsplit_once('#').with_context(|| {
                format!("--bus {s:?}: expected sim-plant:FILE.toml#ASSEMBLY (no '#ASSEMBLY')")
            })?;
            if file.is_empty() || assembly.is_empty() {
                bail!("--bus {s:?}: file and assembly must both be non-empty");
            }
            return Ok(BusSpec::SimPlant {
                file: PathBuf::from(file),
                assembly: assembly.to_string(),
            });
        }
        let addr: BusAddr = s.parse().map_err(|e| {
            anyhow::anyhow!("--bus: {e}; or sim-plant:FILE.toml#ASSEMBLY for the plant without CAN")
        })?;
        Ok(BusSpec::Can(addr))
    }
}

/// One arm as the bus cycle sees it.
pub trait ArmSide {
    /// Number of joints (≤ [`MAX_JOINTS`](crate::MAX_JOINTS)).
    fn dof(&self) -> usize;

    /// Short description for logs (`"sim-plant LWA-4P#II"`).
    fn describe(&self) -> String;

    /// One bus cycle: actuate for the coming period — `Apply` the torque `tau` (N·m, N; length
    /// [`ArmSide::dof`]), `Hold` the last applied torque, or `Brake` (zero torque, brakes on /
    /// CiA 402 quick stop) — then write the sampled state into `out.q`, `out.dq`, `out.status`
    /// (first `dof` entries). Allocates nothing.
    fn exchange(
        &mut self,
        actuation: Actuation,
        tau: &[f64],
        out: &mut JointState,
    ) -> anyhow::Result<()>;

    /// Writes what the arm side knows of each module's health (NMT state, heartbeat, EMCY)
    /// into `out` (`out.modules`, `out.n`; the caller stamps it). Allocates nothing. The
    /// default, for an arm side without CAN modules: `n = 0`.
    fn health(&self, out: &mut ArmHealth) {
        out.n = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_specs() {
        assert_eq!(
            BusSpec::parse("sim-plant:data/a.toml#II").unwrap(),
            BusSpec::SimPlant {
                file: "data/a.toml".into(),
                assembly: "II".into()
            }
        );
        assert_eq!(
            BusSpec::parse("sim:x.toml#I").unwrap(),
            BusSpec::Can(BusAddr::Sim {
                file: "x.toml".into(),
                assembly: "I".into()
            })
        );
        assert_eq!(
            BusSpec::parse("socketcan:can0").unwrap(),
            BusSpec::Can(BusAddr::SocketCan {
                iface: "can0".into()
            })
        );
        assert!(matches!(
            BusSpec::parse("socketcand:127.0.0.1:29536/can0"),
            Ok(BusSpec::Can(BusAddr::Socketcand { port: 29536, .. }))
        ));
        let e = BusSpec::parse("sim-plant:x.toml").unwrap_err().to_string();
        assert!(e.contains("#ASSEMBLY"), "{e}");
        let e = BusSpec::parse("tcp:x").unwrap_err().to_string();
        assert!(e.contains("tcp:x") && e.contains("sim-plant:"), "{e}");
        assert!(BusSpec::parse("nothing").is_err());
    }
}
