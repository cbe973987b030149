//! The closed loop over the simulated bus in virtual time: commission → [`super::configure`]
//! → per period [`super::CyclicMaster::cycle`] → [`ControlStep::step`] (the same control step
//! as the direct plant mode of [`crate::experiment`]) → next cycle, on a
//! [`sim::assembly::SimAssembly`] with its physics plant (firmware of every module in the loop).
//!
//! Errors are the **true** tracking errors `q_d(t) − q(t)` with `q` the plant's state and `t` the
//! plant's time at the sample (the plant writes its state back every
//! `sim::assembly::PLANT_PERIOD` = 1 ms, SYNCs fall on those instants, so `t` = the SYNC time).
//!
//! Latency of this loop: the torque computed from the sample of SYNC k is sent at once, applied
//! by the firmware at SYNC k+1 (one period), and picked up by the plant device at its first 1 ms
//! boundary after that SYNC (the device polls at the SYNC instant itself just before the SYNC
//! frame has crossed the bus): `T + 1 ms` from SYNC k, i.e. 3 ms at 500 Hz, 2 ms at 1 kHz. The
//! plant device also writes back, at each boundary, the state one plant period ahead, so the
//! TPDO of SYNC k reports the plant state at `t_k + 1 ms`; errors are therefore taken at the
//! plant's own time. The controller is (correctly for real hardware) given the SYNC time
//! `t_k`, so in this simulation it compares `q(t_k + 1 ms)` with `q_d(t_k)` and the arm lags
//! the reference by ≈ 1 ms: measured, this is the *whole* difference to the direct mode —
//! evaluating the reference at `t_k + 1 ms` instead reproduces the direct run with one period
//! of delay to 3 digits (ID on III and PBAFC on I, 20 s at 500 Hz). After call k returns, the plant acts on the torque computed after call
//! k − 2 (checked per joint as `max_applied_vs_permille`).

use std::sync::Arc;
use std::time::Instant as WallInstant;

use protocol::time::Instant;
use sim::assembly::SimAssembly;

use super::{CycleBudget, CycleStats, CyclicError, CyclicOptions, TpdoLayout, configure};
use crate::commission::{CommissionError, CommissionOptions, commission};
use crate::experiment::{ControlStep, ExperimentError, ExperimentSpec, VelocitySource};

/// Why a tracking run could not run (an unstable run is a result: `stable: false`).
#[derive(Debug, thiserror::Error)]
pub enum TrackingError {
    /// Commissioning failed.
    #[error("commissioning: {0}")]
    Commission(#[from] CommissionError),
    /// Configuring or cycling failed.
    #[error("cyclic master: {0}")]
    Cyclic(#[from] CyclicError),
    /// The control step could not be built.
    #[error("control step: {0}")]
    Experiment(#[from] ExperimentError),
    /// The assembly has no plant.
    #[error("the simulated assembly has no plant")]
    NoPlant,
}

/// Outcome of [`run_tracking`]. Per-joint lists in joint order; rad, N·m, s.
#[derive(Clone, Debug)]
pub struct TrackingResult {
    /// Law name.
    pub controller: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Simulated time of the loop, s.
    pub duration_s: f64,
    /// Periods run.
    pub cycles: u64,
    /// No stability limit tripped and no cycle error.
    pub stable: bool,
    /// Why the run stopped early.
    pub stop_reason: Option<String>,
    /// RMS of the true error per joint.
    pub rms_error: Vec<f64>,
    /// RMS over the last quarter of the cycles.
    pub rms_error_final: Vec<f64>,
    /// Max |q_d − q| per joint.
    pub max_error: Vec<f64>,
    /// Max |commanded torque| per joint.
    pub max_torque: Vec<f64>,
    /// Max |plant applied torque − the ‰ command the firmware received, in N·m| per joint.
    pub max_applied_vs_permille: Vec<f64>,
    /// Max |‰ command in N·m − controller torque| per joint (quantization and ‰ clamping).
    pub max_quantization: Vec<f64>,
    /// One ‰ of rated torque per joint, N·m.
    pub permille_nm: Vec<f64>,
    /// TPDO layout chosen.
    pub layout: TpdoLayout,
    /// Computed budget of that layout.
    pub budget: CycleBudget,
    /// Counters of the exchange.
    pub stats: CycleStats,
    /// Commissioning bus time, ms.
    pub commission_bus_ms: f64,
    /// Wall-clock time of the loop, s.
    pub wall_s: f64,
}

/// Runs `spec`'s controller on `asm` through the full stack at `opts.rate_hz` for
/// `spec.duration_s` (`spec.rate_hz` is replaced by `opts.rate_hz`; with a position-only TPDO the
/// velocity always comes from the Kalman filter). Stops at `spec.limits.max_error`.
pub fn run_tracking(
    mut asm: SimAssembly,
    spec: &ExperimentSpec,
    opts: &CyclicOptions,
) -> Result<TrackingResult, TrackingError> {
    let plant = asm.plant().cloned().ok_or(TrackingError::NoPlant)?;
    let c = commission(&mut asm, &CommissionOptions::virtual_time())?;
    let mut master = configure(&mut asm, &c, opts)?;
    let n = master.dof();
    let mut spec = spec.clone();
    spec.rate_hz = opts.rate_hz;
    if master.layout() == TpdoLayout::PositionOnly {
        spec.velocity = VelocitySource::Kalman;
    }
    let res: Vec<f64> = (0..n).map(|j| master.resolution(j)).collect();
    let mut step = ControlStep::new(&spec, Arc::new(c.model.clone()), &res, 0.0)?;
    let mut sample = master.sample_buffer();
    let mut tau = vec![0.0; n];
    let mut sent = vec![0.0; n];
    let mut sent_q = vec![0.0; n];
    let (mut qd, mut dqd, mut ddqd) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let traj = crate::control::PaperTrajectory::new(n);
    let cycles = (spec.duration_s * opts.rate_hz).round() as u64;
    let final_from = cycles - cycles / 4;
    let mut sum = vec![0.0; n];
    let mut sum_final = vec![0.0; n];
    let mut max_error = vec![0.0f64; n];
    let mut max_torque = vec![0.0f64; n];
    let mut max_applied = vec![0.0f64; n];
    let mut max_quant = vec![0.0f64; n];
    let permille_nm: Vec<f64> = (0..n).map(|j| master.rated_torque(j) / 1000.0).collect();
    let mut stop_reason = None;
    let mut t0: Option<f64> = None;
    let wall = WallInstant::now();
    let mut k = 0u64;
    while k < cycles {
        // `sent` is what the firmware gets this cycle; the plant picks it up after SYNC.
        sent.copy_from_slice(&tau);
        if let Err(e) = master.cycle(&mut asm, &sent, &mut sample) {
            stop_reason = Some(e.to_string());
            break;
        }
        let t_sample = (sample.time - Instant::ZERO).as_secs_f64();
        let t_start = *t0.get_or_insert(t_sample);
        let t = t_sample - t_start;
        {
            let p = plant.borrow();
            let tp = p.time().as_secs_f64() - t_start;
            traj.sample(tp, &mut qd, &mut dqd, &mut ddqd);
            for j in 0..n {
                let e = qd[j] - p.q()[j];
                sum[j] += e * e;
                if k >= final_from {
                    sum_final[j] += e * e;
                }
                max_error[j] = max_error[j].max(e.abs());
                if k >= 2 {
                    // After call k the plant acts on the torque computed after call k − 2.
                    let cmd = f64::from(master.permille(j, sent_q[j])) * permille_nm[j];
                    max_applied[j] = max_applied[j].max((p.applied_torque()[j] - cmd).abs());
                }
            }
            if let Some(j) =
                (0..n).find(|&j| max_error[j].is_nan() || max_error[j] > spec.limits.max_error)
            {
                stop_reason = Some(format!(
                    "joint {j}: |q_d − q| = {} rad > {} rad at t = {t:.3} s",
                    max_error[j], spec.limits.max_error
                ));
                k += 1;
                break;
            }
        }
        // `sent` (computed after call k − 1) becomes "computed after call k − 2" next round.
        sent_q.copy_from_slice(&sent);
        let dq = sample.has_velocity.then_some(&sample.dq[..]);
        if let Err(e) = step.step(t, &sample.q, dq, &mut tau) {
            stop_reason = Some(format!("control law: {e}"));
            k += 1;
            break;
        }
        for j in 0..n {
            let cmd = f64::from(master.permille(j, tau[j])) * permille_nm[j];
            max_quant[j] = max_quant[j].max((cmd - tau[j]).abs());
            max_torque[j] = max_torque[j].max(tau[j].abs());
        }
        k += 1;
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let _ = master.stop(&mut asm);
    let kf = (k.saturating_sub(final_from)).max(1) as f64;
    Ok(TrackingResult {
        controller: step.controller().name().to_string(),
        rate_hz: opts.rate_hz,
        duration_s: k as f64 / opts.rate_hz,
        cycles: k,
        stable: stop_reason.is_none(),
        stop_reason,
        rms_error: sum.iter().map(|s| (s / k.max(1) as f64).sqrt()).collect(),
        rms_error_final: sum_final.iter().map(|s| (s / kf).sqrt()).collect(),
        max_error,
        max_torque,
        max_applied_vs_permille: max_applied,
        max_quantization: max_quant,
        permille_nm,
        layout: master.layout(),
        budget: master.budget(),
        stats: master.stats(),
        commission_bus_ms: c.timing.bus_ms,
        wall_s,
    })
}
