//! The physics plant as the arm side of the real-time loop (`--bus sim-plant:FILE.toml#ASSEMBLY`):
//! [`SimPlantArm`] implements `modrob_rt::arm_side::ArmSide` over `sim::plant::Plant`, in-process, no
//! CAN bus (moved here from `rt::arm` so that `modrob-rt` does not depend on `sim`).

use core::time::Duration;

use anyhow::{Context, bail};
use modrob_rt::arm_side::ArmSide;
use modrob_rt::gate::Actuation;
use modrob_rt::payload::{
    JOINT_BEYOND_LIMITS, JOINT_BRAKED, JOINT_SATURATED, JointState, MAX_JOINTS,
};
use protocol::record::ModuleRecord;
use sim::plant::{Plant, PlantConfig};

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
        out.dq[..n].copy_from_slice(self.plant.sensed_dq());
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

/// The elastic plant's gears as the MJCF export takes them
/// ([`modrob_model::mjcf::to_mjcf_elastic`]): one [`modrob_model::mjcf::GearSpring`] per joint,
/// stiffness N·m/rad, damping N·m·s/rad, output inertia kg·m².
pub fn mjcf_gears(elastic: &sim::plant::ElasticConfig) -> Vec<modrob_model::mjcf::GearSpring> {
    elastic
        .joints
        .iter()
        .map(|j| modrob_model::mjcf::GearSpring {
            stiffness: j.stiffness,
            damping: j.damping,
            output_inertia: j.output_inertia,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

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
