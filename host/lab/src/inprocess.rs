//! The same controller and plant in one process, no IPC: the reference the two-process run is
//! compared against (same [`ControlCycle`], same [`SimPlantArm`], same rate and seed).
//!
//! Cycle k: the arm actuates with the command answering state k−1 and advances one period,
//! state k is sampled (braked at k = 0, as the bus is in the cycle it is enabled), the
//! controller answers it — the bus cycle without the shared memory, the pacing and the gate.

use core::time::Duration;

use protocol::record::ModuleRecord;
use sim::plant::PlantConfig;

use modrob_rt::arm_side::ArmSide;
use modrob_rt::control_loop::{
    ControlCycle, ControllerKind, MotionRequest, TrackingSummary, Tuning,
};
use modrob_rt::gate::Actuation;
use modrob_rt::payload::{ArmState, JointState, TorqueCommand};

use crate::plant_arm::SimPlantArm;

/// One in-process run: the law, its gains, the plant and how long.
#[derive(Clone, Debug)]
pub struct TrackRun {
    /// The control law.
    pub kind: ControllerKind,
    /// Its gains.
    pub tuning: Tuning,
    /// The simulated plant.
    pub plant: PlantConfig,
    /// Seed of the plant's noise.
    pub seed: u64,
    /// Cycle rate, Hz.
    pub rate_hz: u32,
    /// Arm time to run, s.
    pub duration_s: f64,
    /// What to command (resolved at the plant's start, q = 0, and checked against the limits).
    pub motion: MotionRequest,
}

/// The result of an in-process run.
#[derive(Clone, Debug)]
pub struct TrackOutcome {
    /// Tracking figures.
    pub summary: TrackingSummary,
    /// The plant's joint positions at the end, rad (m).
    pub final_q: Vec<f64>,
}

/// Runs `run.kind` on the plant of `records` for `run.duration_s` of arm time at `run.rate_hz`.
pub fn track(records: &[ModuleRecord], name: &str, run: TrackRun) -> anyhow::Result<TrackOutcome> {
    track_with_progress(records, name, run, None)
}

/// [`track`], adding each period's arm time to `progress` (for a progress display).
pub fn track_with_progress(
    records: &[ModuleRecord],
    name: &str,
    run: TrackRun,
    progress: Option<&crate::experiment::Progress>,
) -> anyhow::Result<TrackOutcome> {
    let TrackRun {
        kind,
        tuning,
        plant,
        seed,
        rate_hz,
        duration_s,
        motion,
    } = run;
    anyhow::ensure!(rate_hz > 0, "rate must be > 0 Hz");
    let period_ns = 1_000_000_000u64 / u64::from(rate_hz);
    let mut arm = SimPlantArm::new(name, records, plant, seed, Duration::from_nanos(period_ns))?;
    let mut cycle = ControlCycle::new(kind, tuning, records)?;
    let n = cycle.dof();
    let start = vec![0.0; n];
    cycle.set_motion(
        motion
            .resolve(cycle.model(), &start, Some(duration_s))?
            .motion,
    );
    let mut st = JointState::ZERO;
    let mut cmd = TorqueCommand::ZERO;
    let mut k = 0u64;
    loop {
        let act = if k == 0 {
            Actuation::Brake
        } else {
            Actuation::Apply
        };
        arm.exchange(act, &cmd.tau, &mut st)?;
        st.seq = k;
        st.t_ns = k * period_ns;
        st.period_ns = period_ns;
        st.arm_state = ArmState::Running as u32;
        cycle
            .step(&st, &mut cmd)
            .map_err(|e| anyhow::anyhow!("control cycle: {e}"))?;
        if cycle.elapsed_s() >= duration_s {
            break;
        }
        if let Some(p) = progress {
            p.add_ns(period_ns);
        }
        k += 1;
    }
    Ok(TrackOutcome {
        summary: cycle.summary(),
        final_q: st.q[..n].to_vec(),
    })
}
