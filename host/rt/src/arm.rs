//! The arm side of the bus cycle: what `modrob bus` drives once per period.
//!
//! [`ArmSide`] is the seam between the bus-cycle loop and the hardware: the physics plant alone
//! ([`SimPlantArm`], in-process, `--bus sim-plant:FILE.toml#ASSEMBLY`), or the CANopen master
//! over a [`crate::bus::CanBus`] (`crate::cyclic::rt_arm::CanopenArm`): the in-process
//! simulated bus with the firmware of every module and the plant (`sim:FILE.toml#ASSEMBLY`),
//! SocketCAN (`socketcan:IFACE`) or socketcand (`socketcand:HOST:PORT/CHANNEL`, e.g. `modrob
//! sim --socketcand`).

use core::time::Duration;
use std::path::PathBuf;

use anyhow::{Context, bail};
use protocol::record::ModuleRecord;
use sim::plant::{Plant, PlantConfig};

use super::gate::Actuation;
use super::payload::{JOINT_BEYOND_LIMITS, JOINT_BRAKED, JOINT_SATURATED, JointState, MAX_JOINTS};
use crate::bus::BusAddr;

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
    /// Number of joints (≤ [`MAX_JOINTS`]).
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
}

/// Integration steps per control period: the plant's step is the period divided into equal
/// parts of at most 0.2 ms (`sim::plant::DEFAULT_STEP`), so each cycle is whole RK4 steps.
pub fn plant_step(period: Duration) -> Duration {
    let max = sim::plant::DEFAULT_STEP.as_nanos().max(1);
    let parts = period.as_nanos().div_ceil(max).max(1);
    Duration::from_nanos((period.as_nanos() / parts) as u64)
}

/// The simulated arm: `sim::plant::Plant` advanced by one period per cycle.
///
/// Brake: zero torque and the joints held where they are (velocity zeroed, no integration) —
/// the simulated counterpart of the modules' holding brakes.
pub struct SimPlantArm {
    plant: Plant,
    name: String,
    period: Duration,
    zeros: [f64; MAX_JOINTS],
    q_buf: [f64; MAX_JOINTS],
    braked: bool,
}

impl SimPlantArm {
    /// The plant of `records` with `config` (its step is replaced by [`plant_step`]) and encoder
    /// noise seed `seed`, advanced by `period` per cycle.
    pub fn new(
        name: &str,
        records: &[ModuleRecord],
        config: PlantConfig,
        seed: u64,
        period: Duration,
    ) -> anyhow::Result<SimPlantArm> {
        let config = config.with_step(plant_step(period));
        let plant = Plant::new(records, config, seed)
            .with_context(|| format!("building the simulated plant of {name}"))?;
        if plant.dof() > MAX_JOINTS {
            bail!(
                "{name}: {} joints, the real-time services carry at most {MAX_JOINTS}",
                plant.dof()
            );
        }
        Ok(SimPlantArm {
            plant,
            name: name.to_string(),
            period,
            zeros: [0.0; MAX_JOINTS],
            q_buf: [0.0; MAX_JOINTS],
            braked: true,
        })
    }

    /// The plant (for tests and summaries).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

impl ArmSide for SimPlantArm {
    fn dof(&self) -> usize {
        self.plant.dof()
    }

    fn describe(&self) -> String {
        format!("sim-plant {}", self.name)
    }

    fn exchange(
        &mut self,
        actuation: Actuation,
        tau: &[f64],
        out: &mut JointState,
    ) -> anyhow::Result<()> {
        let n = self.plant.dof();
        let mut saturated = sim::plant::JointSet::EMPTY;
        match actuation {
            Actuation::Apply => {
                saturated = self.plant.set_torque(&tau[..n])?;
                self.braked = false;
            }
            Actuation::Hold => saturated = self.plant.saturated(),
            Actuation::Brake => {
                if !self.braked || self.plant.dq().iter().any(|v| *v != 0.0) {
                    self.plant.set_torque(&self.zeros[..n])?;
                    self.q_buf[..n].copy_from_slice(self.plant.q());
                    self.plant.set_state(&self.q_buf[..n], &self.zeros[..n])?;
                }
                self.braked = true;
            }
        }
        if !self.braked {
            self.plant.advance(self.period)?;
        }
        self.plant.measure_q_into(&mut out.q[..n]);
        out.dq[..n].copy_from_slice(self.plant.dq());
        let beyond = self.plant.beyond_limits();
        for j in 0..n {
            let mut s = 0;
            if saturated.contains(j) {
                s |= JOINT_SATURATED;
            }
            if beyond.contains(j) {
                s |= JOINT_BEYOND_LIMITS;
            }
            if self.braked {
                s |= JOINT_BRAKED;
            }
            out.status[j] = s;
        }
        out.n = n as u32;
        Ok(())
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

    #[test]
    fn plant_steps_divide_the_period() {
        assert_eq!(
            plant_step(Duration::from_millis(1)),
            Duration::from_micros(200)
        );
        assert_eq!(
            plant_step(Duration::from_micros(250)),
            Duration::from_micros(125)
        );
        assert_eq!(
            plant_step(Duration::from_millis(2)),
            Duration::from_micros(200)
        );
        assert_eq!(
            plant_step(Duration::from_micros(100)),
            Duration::from_micros(100)
        );
    }
}
