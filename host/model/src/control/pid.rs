//! Decentralized PID with feed-forward per axis, the paper's baseline (§V, after Siciliano et al.
//! §8.3.1): every joint is treated as the actuator inertia `J_i = k_r,i² I_m,i` alone
//! ([`JointParams::reflected_inertia`]), link couplings and gravity left as disturbances.
//!
//! Law, per joint, with `e = q_d − q` and the integral `x = ∫ e dt`:
//! `u = J q̈_d + f(v) + K_P e + K_D ė + K_I x`.
//! On the plant `J q̈ = u − f` the error obeys `J ë + K_D ė + K_P e + K_I x = 0`, i.e. the
//! closed-loop characteristic polynomial is `J s³ + K_D s² + K_P s + K_I`. The gains place its
//! roots at the designed `(s² + 2ζω_n s + ω_n²)(s + p)`, a complex pair of natural frequency ω_n
//! and damping ζ plus a real integral pole `p = integral_pole · ω_n` (default `p = ω_n`):
//!
//! `K_D = J (2ζω_n + p)`, `K_P = J (ω_n² + 2ζω_n p)`, `K_I = J ω_n² p`.
//!
//! Anti-windup by conditional integration: a cycle whose unsaturated command exceeds the torque
//! limit does not integrate an error of the same sign as the command (the integral only unwinds).

use super::controller::{Controller, Measured, Reference, check_cycle};
use super::error::ControlError;
use super::friction::FrictionConfig;
use super::gains::{PAPER_OMEGA_N, PAPER_ZETA};
use super::saturation::Saturation;
use super::{ArmDynamics, JointParams};

/// Tuning of the decentralized PID.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PidTuning {
    /// Natural frequency of the dominant pole pair, rad/s.
    pub omega_n: f64,
    /// Damping ratio of the dominant pole pair.
    pub zeta: f64,
    /// Integral pole as a multiple of ω_n (`p = integral_pole · ω_n`), > 0.
    pub integral_pole: f64,
}

impl Default for PidTuning {
    /// The paper's ω_n = 55 rad/s, ζ = 0.65, integral pole at ω_n.
    fn default() -> Self {
        PidTuning {
            omega_n: PAPER_OMEGA_N,
            zeta: PAPER_ZETA,
            integral_pole: 1.0,
        }
    }
}

/// Gains of one axis: `K_P` (N·m/rad), `K_I` (N·m/(rad·s)), `K_D` (N·m·s/rad) and the inertia
/// `J` (kg·m²) used for feed-forward and tuning.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PidAxisGains {
    /// Proportional gain, N·m/rad.
    pub kp: f64,
    /// Integral gain, N·m/(rad·s).
    pub ki: f64,
    /// Derivative gain, N·m·s/rad.
    pub kd: f64,
    /// Actuator inertia the axis is tuned on, kg·m².
    pub inertia: f64,
}

impl PidAxisGains {
    /// Gains placing the roots of `J s³ + K_D s² + K_P s + K_I` at the designed poles (module doc).
    pub fn tune(inertia: f64, tuning: &PidTuning) -> Self {
        let w = tuning.omega_n;
        let z = tuning.zeta;
        let p = tuning.integral_pole * w;
        PidAxisGains {
            kp: inertia * (w * w + 2.0 * z * w * p),
            ki: inertia * w * w * p,
            kd: inertia * (2.0 * z * w + p),
            inertia,
        }
    }
}

/// Decentralized PID with inertia and friction feed-forward, integrator anti-windup.
#[derive(Clone, Debug)]
pub struct DecentralizedPid {
    gains: Vec<PidAxisGains>,
    friction: FrictionConfig,
    beta: Vec<[f64; 2]>,
    saturation: Saturation,
    integral: Vec<f64>,
    tau: Vec<f64>,
}

impl DecentralizedPid {
    /// Tunes every axis on its [`JointParams::reflected_inertia`] (must be positive).
    pub fn new(
        joints: &[JointParams],
        tuning: PidTuning,
        friction: FrictionConfig,
    ) -> Result<Self, ControlError> {
        for (what, value) in [
            ("omega_n", tuning.omega_n),
            ("zeta", tuning.zeta),
            ("integral_pole", tuning.integral_pole),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ControlError::Parameter {
                    what,
                    joint: 0,
                    value,
                    requirement: "must be positive and finite (applies to all joints)",
                });
            }
        }
        if let Some(joint) = joints
            .iter()
            .position(|j| !(j.reflected_inertia.is_finite() && j.reflected_inertia > 0.0))
        {
            return Err(ControlError::Parameter {
                what: "reflected_inertia",
                joint,
                value: joints[joint].reflected_inertia,
                requirement: "must be positive to tune a decentralized PID",
            });
        }
        let n = joints.len();
        Ok(DecentralizedPid {
            gains: joints
                .iter()
                .map(|j| PidAxisGains::tune(j.reflected_inertia, &tuning))
                .collect(),
            beta: joints.iter().map(|j| friction.initial(j)).collect(),
            friction,
            saturation: Saturation::new(joints.iter().map(|j| j.torque_limit).collect())?,
            integral: vec![0.0; n],
            tau: vec![0.0; n],
        })
    }

    /// Per-axis gains.
    pub fn gains(&self) -> &[PidAxisGains] {
        &self.gains
    }

    /// Integral of the position error per joint, rad·s.
    pub fn integral(&self) -> &[f64] {
        &self.integral
    }
}

impl Controller for DecentralizedPid {
    fn dof(&self) -> usize {
        self.tau.len()
    }

    fn update(
        &mut self,
        _dynamics: &mut dyn ArmDynamics,
        state: &Measured<'_>,
        reference: &Reference<'_>,
        dt: f64,
        tau_out: &mut [f64],
    ) -> Result<(), ControlError> {
        let n = self.dof();
        check_cycle(n, None, state, reference, dt, tau_out)?;
        for i in 0..n {
            let g = &self.gains[i];
            let e = reference.q[i] - state.q[i];
            let de = reference.dq[i] - state.dq[i];
            let v = self.friction.pick(reference.dq[i], state.dq[i]);
            let u = g.inertia * reference.ddq[i]
                + self.friction.torque(self.beta[i], v)
                + g.kp * e
                + g.kd * de
                + g.ki * self.integral[i];
            self.tau[i] = u;
            let winding_up = self.saturation.exceeds(i, u) && e * u > 0.0;
            if !winding_up {
                self.integral[i] += e * dt;
            }
        }
        self.saturation.apply(&self.tau, tau_out);
        Ok(())
    }

    fn reset(&mut self) {
        self.integral.iter_mut().for_each(|x| *x = 0.0);
        self.saturation.reset();
    }

    fn saturation(&self) -> &Saturation {
        &self.saturation
    }

    fn name(&self) -> &'static str {
        "pid"
    }
}
