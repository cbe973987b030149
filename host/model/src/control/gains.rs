//! Diagonal gain matrices of the model-based laws, from natural frequency / damping or explicit.

use super::error::{ControlError, check_positive};

/// Paper's natural frequency for ID and PID, rad/s (§V, Fig. 6; Fig. 8 uses 50).
pub const PAPER_OMEGA_N: f64 = 55.0;
/// Paper's damping ratio for ID and PID (§V).
pub const PAPER_ZETA: f64 = 0.65;
/// Paper's passivity-based gains `K_V = K = 30 I` (Fig. 7; Fig. 8 uses 50).
pub const PAPER_PB_GAIN: f64 = 30.0;

/// Diagonals of `K_P` (1/s²) and `K_D` (1/s) of the inverse-dynamics law: the closed loop with an
/// exact model is `ë + K_D ė + K_P e = 0` per joint.
#[derive(Clone, Debug, PartialEq)]
pub struct IdGains {
    /// Diagonal of K_P, 1/s².
    pub kp: Vec<f64>,
    /// Diagonal of K_D, 1/s.
    pub kd: Vec<f64>,
}

impl IdGains {
    /// `K_P = ω_n² I`, `K_D = 2ζω_n I`: every joint's error behaves like a 2nd-order system with
    /// natural frequency `omega_n` (rad/s) and damping `zeta`.
    pub fn from_natural_frequency(dof: usize, omega_n: f64, zeta: f64) -> Self {
        IdGains {
            kp: vec![omega_n * omega_n; dof],
            kd: vec![2.0 * zeta * omega_n; dof],
        }
    }

    /// The paper's ω_n = 55 rad/s, ζ = 0.65.
    pub fn paper(dof: usize) -> Self {
        Self::from_natural_frequency(dof, PAPER_OMEGA_N, PAPER_ZETA)
    }

    pub(crate) fn validate(&self, dof: usize) -> Result<(), ControlError> {
        check_positive("kp", &self.kp, dof)?;
        check_positive("kd", &self.kd, dof)
    }
}

/// Diagonals of `K_V` (1/s) and `K` (N·m·s/rad) of the passivity-based law (paper Eq. 4).
#[derive(Clone, Debug, PartialEq)]
pub struct PbGains {
    /// Diagonal of K_V, 1/s: `r = ė + K_V e`.
    pub kv: Vec<f64>,
    /// Diagonal of K (the paper's K_r), N·m·s/rad: the feedback `K r`.
    pub k: Vec<f64>,
}

impl PbGains {
    /// `K_V = kv I`, `K = k I`.
    pub fn uniform(dof: usize, kv: f64, k: f64) -> Self {
        PbGains {
            kv: vec![kv; dof],
            k: vec![k; dof],
        }
    }

    /// The paper's `K_V = K = 30 I`.
    pub fn paper(dof: usize) -> Self {
        Self::uniform(dof, PAPER_PB_GAIN, PAPER_PB_GAIN)
    }

    pub(crate) fn validate(&self, dof: usize) -> Result<(), ControlError> {
        check_positive("kv", &self.kv, dof)?;
        check_positive("k", &self.k, dof)
    }
}

/// Diagonal of `K_Δβ` of the PBAFC adaptive law `β̂̇ = K_Δβ⁻¹ Y(q̇)ᵀ r`, per joint
/// `[viscous, Coulomb]` entries (units N·m·s²/rad² and N·m·s/rad² respectively, such that β̂̇ has
/// the units of β per second). Only a diagonal `K_Δβ` is supported.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptationGains {
    /// `[K_Δβ,v,i, K_Δβ,c,i]` per joint.
    pub k_delta_beta: Vec<[f64; 2]>,
}

impl AdaptationGains {
    /// `K_Δβ = k I`.
    pub fn uniform(dof: usize, k: f64) -> Self {
        AdaptationGains {
            k_delta_beta: vec![[k, k]; dof],
        }
    }

    /// The paper's `K_Δβ = I`.
    pub fn paper(dof: usize) -> Self {
        Self::uniform(dof, 1.0)
    }

    pub(crate) fn validate(&self, dof: usize) -> Result<(), ControlError> {
        let v: Vec<f64> = self.k_delta_beta.iter().map(|k| k[0]).collect();
        let c: Vec<f64> = self.k_delta_beta.iter().map(|k| k[1]).collect();
        check_positive("k_delta_beta (viscous)", &v, dof)?;
        check_positive("k_delta_beta (coulomb)", &c, dof)
    }
}
