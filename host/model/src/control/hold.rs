//! Gravity-compensation holding mode, the safe state between tasks:
//! `u = g(q) + K_P (q_hold − q) − K_D q̇`.
//!
//! The reference is ignored; `q_hold` is the position at the first cycle after construction or
//! [`Controller::reset`], or set by [`GravityHold::hold_at`]. Gains are deliberately small: by
//! default tuned on the actuator inertia alone, `K_P = J ω_h²`, `K_D = 2 ζ_h J ω_h` with
//! ω_h = 10 rad/s, ζ_h = 1 — a soft spring that keeps a compensated arm from drifting without
//! fighting a person pushing it. No friction compensation (friction helps holding).

use super::controller::{Controller, Measured, Reference, check_cycle};
use super::error::{ControlError, check_finite, check_non_negative};
use super::saturation::Saturation;
use super::{ArmDynamics, JointParams};

/// Default holding bandwidth ω_h, rad/s.
pub const HOLD_OMEGA: f64 = 10.0;
/// Default holding damping ζ_h.
pub const HOLD_ZETA: f64 = 1.0;

/// Gravity compensation with a weak PD around a held position.
#[derive(Clone, Debug)]
pub struct GravityHold {
    kp: Vec<f64>,
    kd: Vec<f64>,
    q_hold: Vec<f64>,
    held: bool,
    saturation: Saturation,
    tau: Vec<f64>,
}

impl GravityHold {
    /// Default small gains from each joint's reflected inertia (module doc). Joints with zero
    /// reflected inertia get pure gravity compensation (zero gains).
    pub fn new(joints: &[JointParams]) -> Result<Self, ControlError> {
        let j: Vec<f64> = joints
            .iter()
            .map(|j| j.reflected_inertia.max(0.0))
            .collect();
        let kp = j.iter().map(|j| j * HOLD_OMEGA * HOLD_OMEGA).collect();
        let kd = j.iter().map(|j| 2.0 * HOLD_ZETA * j * HOLD_OMEGA).collect();
        Self::build(joints, kp, kd)
    }

    /// Explicit gains: `kp` in N·m/rad, `kd` in N·m·s/rad, one per joint, non-negative.
    pub fn with_gains(
        joints: &[JointParams],
        kp: Vec<f64>,
        kd: Vec<f64>,
    ) -> Result<Self, ControlError> {
        let n = joints.len();
        check_non_negative("hold kp", &kp, n)?;
        check_non_negative("hold kd", &kd, n)?;
        Self::build(joints, kp, kd)
    }

    fn build(joints: &[JointParams], kp: Vec<f64>, kd: Vec<f64>) -> Result<Self, ControlError> {
        let n = joints.len();
        Ok(GravityHold {
            kp,
            kd,
            q_hold: vec![0.0; n],
            held: false,
            saturation: Saturation::new(joints.iter().map(|j| j.torque_limit).collect())?,
            tau: vec![0.0; n],
        })
    }

    /// Holds `q` (rad) from now on.
    pub fn hold_at(&mut self, q: &[f64]) -> Result<(), ControlError> {
        check_finite("q_hold", q, self.q_hold.len())?;
        self.q_hold.copy_from_slice(q);
        self.held = true;
        Ok(())
    }

    /// The held position, once known.
    pub fn held_position(&self) -> Option<&[f64]> {
        self.held.then_some(self.q_hold.as_slice())
    }

    /// Gains `(kp, kd)`.
    pub fn gains(&self) -> (&[f64], &[f64]) {
        (&self.kp, &self.kd)
    }
}

impl Controller for GravityHold {
    fn dof(&self) -> usize {
        self.tau.len()
    }

    fn update(
        &mut self,
        dynamics: &mut dyn ArmDynamics,
        state: &Measured<'_>,
        reference: &Reference<'_>,
        dt: f64,
        tau_out: &mut [f64],
    ) -> Result<(), ControlError> {
        let n = self.dof();
        check_cycle(n, Some(dynamics.dof()), state, reference, dt, tau_out)?;
        if !self.held {
            self.q_hold.copy_from_slice(state.q);
            self.held = true;
        }
        dynamics.gravity(state.q, &mut self.tau);
        for i in 0..n {
            self.tau[i] += self.kp[i] * (self.q_hold[i] - state.q[i]) - self.kd[i] * state.dq[i];
        }
        self.saturation.apply(&self.tau, tau_out);
        Ok(())
    }

    fn reset(&mut self) {
        self.held = false;
        self.saturation.reset();
    }

    fn saturation(&self) -> &Saturation {
        &self.saturation
    }

    fn name(&self) -> &'static str {
        "hold"
    }
}
