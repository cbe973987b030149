//! Inverse-dynamics (computed-torque) control, paper §IV:
//! `u_ID = M(q)(q̈_d + K_P e + K_D ė) + C(q, q̇) q̇ + f(v) + g(q)`, `e = q_d − q`.
//!
//! One Newton-Euler call with `ddq = q̈_d + K_P e + K_D ė` and `dq_ref = q̇`. With an exact model
//! (including friction, evaluated at the measured velocity) every joint's error obeys
//! `ë + K_D ė + K_P e = 0`.

use super::controller::{Controller, Measured, Reference, check_cycle};
use super::error::ControlError;
use super::friction::FrictionConfig;
use super::gains::IdGains;
use super::saturation::Saturation;
use super::{ArmDynamics, JointParams};

/// The inverse-dynamics controller with its preallocated buffers.
#[derive(Clone, Debug)]
pub struct InverseDynamics {
    gains: IdGains,
    friction: FrictionConfig,
    beta: Vec<[f64; 2]>,
    saturation: Saturation,
    ddq_cmd: Vec<f64>,
    tau: Vec<f64>,
}

impl InverseDynamics {
    /// Builds the controller for `joints.len()` joints. Friction coefficients come from
    /// `friction.init`, torque limits from [`JointParams::torque_limit`].
    pub fn new(
        joints: &[JointParams],
        gains: IdGains,
        friction: FrictionConfig,
    ) -> Result<Self, ControlError> {
        let n = joints.len();
        gains.validate(n)?;
        Ok(InverseDynamics {
            gains,
            beta: joints.iter().map(|j| friction.initial(j)).collect(),
            friction,
            saturation: Saturation::new(joints.iter().map(|j| j.torque_limit).collect())?,
            ddq_cmd: vec![0.0; n],
            tau: vec![0.0; n],
        })
    }

    /// The gains in use.
    pub fn gains(&self) -> &IdGains {
        &self.gains
    }
}

impl Controller for InverseDynamics {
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
        for i in 0..n {
            let e = reference.q[i] - state.q[i];
            let de = reference.dq[i] - state.dq[i];
            self.ddq_cmd[i] = reference.ddq[i] + self.gains.kp[i] * e + self.gains.kd[i] * de;
        }
        dynamics.inverse_dynamics(state.q, state.dq, state.dq, &self.ddq_cmd, &mut self.tau);
        for i in 0..n {
            let v = self.friction.pick(reference.dq[i], state.dq[i]);
            self.tau[i] += self.friction.torque(self.beta[i], v);
        }
        self.saturation.apply(&self.tau, tau_out);
        Ok(())
    }

    fn reset(&mut self) {
        self.saturation.reset();
    }

    fn saturation(&self) -> &Saturation {
        &self.saturation
    }

    fn name(&self) -> &'static str {
        "id"
    }
}
