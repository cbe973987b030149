//! The friction model of paper Eq. (2), `f_i(v) = β_v,i v + β_c,i sign(v)`, with a smoothed sign.
//!
//! Which velocity `v` feeds it is a switch ([`FrictionVelocity`]): the paper compensated friction
//! from the *desired* velocity because its velocity estimate was noisy (paper §V); the adaptive
//! law of PBAFC uses the same velocity in its regressor `Y`, so estimate and compensation agree.

use super::JointParams;

/// Which joint velocity the friction term (and the PBAFC regressor `Y`) is evaluated at.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FrictionVelocity {
    /// The reference velocity q̇_d (the paper's choice, §V): noise-free, exact when tracking.
    #[default]
    Desired,
    /// The measured / estimated velocity q̇ (the textbook law; noisy with a velocity estimate).
    Measured,
}

/// Initial friction coefficients of a controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FrictionInit {
    /// The records' nominal `β_v`, `β_c` ([`JointParams::viscous`], [`JointParams::coulomb`]).
    #[default]
    Nominal,
    /// All zero: no friction compensation for ID/PB/PID; PBAFC starts from β̂(0) = 0 (paper Fig. 7).
    Zero,
}

/// How a controller models friction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrictionConfig {
    /// Velocity the friction term is evaluated at.
    pub velocity: FrictionVelocity,
    /// Velocity scale ε of the smoothed sign `tanh(v / ε)`, rad/s (m/s for prismatic joints);
    /// `0` gives the discontinuous `sign(v)` (with `sign(0) = 0`). Default `1e-3` rad/s:
    /// below ~1 mrad/s the Coulomb term fades out instead of chattering on estimate noise.
    pub sign_scale: f64,
    /// Initial coefficients.
    pub init: FrictionInit,
}

impl Default for FrictionConfig {
    fn default() -> Self {
        FrictionConfig {
            velocity: FrictionVelocity::Desired,
            sign_scale: 1e-3,
            init: FrictionInit::Nominal,
        }
    }
}

impl FrictionConfig {
    /// The smoothed sign `tanh(v / ε)` (or `sign(v)`, `sign(0) = 0`, for ε = 0); dimensionless.
    #[inline]
    pub fn sign(&self, v: f64) -> f64 {
        if self.sign_scale > 0.0 {
            (v / self.sign_scale).tanh()
        } else if v > 0.0 {
            1.0
        } else if v < 0.0 {
            -1.0
        } else {
            0.0
        }
    }

    /// Picks the velocity the friction term uses: `desired` or `measured`, per [`Self::velocity`].
    #[inline]
    pub fn pick(&self, desired: f64, measured: f64) -> f64 {
        match self.velocity {
            FrictionVelocity::Desired => desired,
            FrictionVelocity::Measured => measured,
        }
    }

    /// Initial `[β_v, β_c]` of one joint (N·m·s/rad, N·m) per [`Self::init`].
    pub fn initial(&self, joint: &JointParams) -> [f64; 2] {
        match self.init {
            FrictionInit::Nominal => [joint.viscous, joint.coulomb],
            FrictionInit::Zero => [0.0, 0.0],
        }
    }

    /// Friction torque `β_v v + β_c sign_ε(v)`, N·m (paper Eq. 2).
    #[inline]
    pub fn torque(&self, beta: [f64; 2], v: f64) -> f64 {
        beta[0] * v + beta[1] * self.sign(v)
    }
}
