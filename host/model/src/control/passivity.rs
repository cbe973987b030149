//! Passivity-based control (paper Eq. 4) and its adaptive-friction variant PBAFC (paper §IV):
//!
//! `q̇_a = q̇_d + K_V e`, `q̈_a = q̈_d + K_V ė`, `r = ė + K_V e` (`e = q_d − q`),
//! `u = M(q) q̈_a + C(q, q̇) q̇_a + f̂(v) + g(q) + K r` — one modified Newton-Euler call
//! (De Luca & Ferrajoli) with `dq_ref = q̇_a`.
//!
//! PBAFC adapts `β̂ = [β̂_v,1, β̂_c,1, …]` with `β̂̇ = K_Δβ⁻¹ Y(v)ᵀ r`,
//! `Y(v) = blockdiag([v_i, sign_ε(v_i)])`, where `v` is the velocity chosen by
//! [`FrictionConfig::velocity`] — the same one the compensation `f̂(v) = Y(v) β̂` uses. With
//! `v = q̇` (measured) and an exact model, `V = ½ rᵀ M r + eᵀ K_V K e + ½ β̃ᵀ K_Δβ β̃` has
//! `V̇ = −ėᵀ K ė − eᵀ K_V K K_V e ≤ 0` (Siciliano et al. §8.4.5 argument). With `v = q̇_d` (the
//! paper's experiments) this holds only up to the mismatch `Y(q̇) − Y(q̇_d)`, which vanishes as the
//! tracking error does. The law is integrated by explicit Euler each cycle after the command is
//! computed, so a cycle's command uses β̂(t_k).

use super::controller::{Controller, Measured, Reference, check_cycle};
use super::error::ControlError;
use super::friction::FrictionConfig;
use super::gains::{AdaptationGains, PbGains};
use super::saturation::Saturation;
use super::{ArmDynamics, JointParams};

/// Passivity-based controller, optionally with adaptive friction compensation (PBAFC).
#[derive(Clone, Debug)]
pub struct PassivityBased {
    gains: PbGains,
    adaptation: Option<AdaptationGains>,
    friction: FrictionConfig,
    beta_init: Vec<[f64; 2]>,
    beta: Vec<[f64; 2]>,
    saturation: Saturation,
    dq_a: Vec<f64>,
    ddq_a: Vec<f64>,
    r: Vec<f64>,
    tau: Vec<f64>,
}

impl PassivityBased {
    /// Plain passivity-based control (paper Eq. 4) with fixed friction coefficients from
    /// `friction.init`.
    pub fn new(
        joints: &[JointParams],
        gains: PbGains,
        friction: FrictionConfig,
    ) -> Result<Self, ControlError> {
        Self::build(joints, gains, None, friction)
    }

    /// PBAFC: passivity-based control with the adaptive friction law; β̂(0) from `friction.init`.
    pub fn adaptive(
        joints: &[JointParams],
        gains: PbGains,
        adaptation: AdaptationGains,
        friction: FrictionConfig,
    ) -> Result<Self, ControlError> {
        adaptation.validate(joints.len())?;
        Self::build(joints, gains, Some(adaptation), friction)
    }

    fn build(
        joints: &[JointParams],
        gains: PbGains,
        adaptation: Option<AdaptationGains>,
        friction: FrictionConfig,
    ) -> Result<Self, ControlError> {
        let n = joints.len();
        gains.validate(n)?;
        let beta_init: Vec<[f64; 2]> = joints.iter().map(|j| friction.initial(j)).collect();
        Ok(PassivityBased {
            gains,
            adaptation,
            friction,
            beta: beta_init.clone(),
            beta_init,
            saturation: Saturation::new(joints.iter().map(|j| j.torque_limit).collect())?,
            dq_a: vec![0.0; n],
            ddq_a: vec![0.0; n],
            r: vec![0.0; n],
            tau: vec![0.0; n],
        })
    }

    /// The gains in use.
    pub fn gains(&self) -> &PbGains {
        &self.gains
    }

    /// The friction coefficients `[β_v, β_c]` per joint currently compensated (β̂ for PBAFC).
    pub fn friction_coefficients(&self) -> &[[f64; 2]] {
        &self.beta
    }

    /// The sliding variable `r = ė + K_V e` of the last cycle, rad/s.
    pub fn r(&self) -> &[f64] {
        &self.r
    }
}

impl Controller for PassivityBased {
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
            let kv = self.gains.kv[i];
            self.dq_a[i] = reference.dq[i] + kv * e;
            self.ddq_a[i] = reference.ddq[i] + kv * de;
            self.r[i] = de + kv * e;
        }
        dynamics.inverse_dynamics(state.q, state.dq, &self.dq_a, &self.ddq_a, &mut self.tau);
        for i in 0..n {
            let v = self.friction.pick(reference.dq[i], state.dq[i]);
            self.tau[i] += self.friction.torque(self.beta[i], v) + self.gains.k[i] * self.r[i];
        }
        self.saturation.apply(&self.tau, tau_out);
        if let Some(adaptation) = &self.adaptation {
            for i in 0..n {
                let v = self.friction.pick(reference.dq[i], state.dq[i]);
                let k = adaptation.k_delta_beta[i];
                self.beta[i][0] += dt * v * self.r[i] / k[0];
                self.beta[i][1] += dt * self.friction.sign(v) * self.r[i] / k[1];
            }
        }
        Ok(())
    }

    fn reset(&mut self) {
        self.beta.copy_from_slice(&self.beta_init);
        self.r.iter_mut().for_each(|r| *r = 0.0);
        self.saturation.reset();
    }

    fn saturation(&self) -> &Saturation {
        &self.saturation
    }

    fn friction_estimate(&self) -> Option<&[[f64; 2]]> {
        self.adaptation.as_ref().map(|_| self.beta.as_slice())
    }

    fn name(&self) -> &'static str {
        if self.adaptation.is_some() {
            "pbafc"
        } else {
            "pb"
        }
    }
}
