//! Model-based tracking controllers (paper §IV) and their helpers.
//!
//! Controllers see the arm's model only through [`ArmDynamics`], implemented by the synthesized
//! model (`model::ModelDynamics`) and, in tests, by small hand-written models with known answers.
//! Per-joint actuator and friction data come as [`JointParams`], built from the module records.
//!
//! Every law implements [`Controller`]: `update` computes one cycle (no allocation — buffers are
//! sized from the joint count at construction — and no I/O), validates its inputs first and on
//! error writes nothing. Errors are `e = q_d − q`.
//!
//! | law | type | equation |
//! |---|---|---|
//! | inverse dynamics | [`InverseDynamics`] | `M(q̈_d + K_P e + K_D ė) + C q̇ + f + g` (paper §IV) |
//! | passivity-based | [`PassivityBased::new`] | `M q̈_a + C q̇_a + f + g + K r` (paper Eq. 4) |
//! | PBAFC | [`PassivityBased::adaptive`] | Eq. 4 with `f̂ = Y β̂`, `β̂̇ = K_Δβ⁻¹ Yᵀ r` (§IV) |
//! | decentralized PID | [`DecentralizedPid`] | `J q̈_d + f + K_P e + K_D ė + K_I ∫e` per axis (§V) |
//! | holding mode | [`GravityHold`] | `g(q) + K_P (q_hold − q) − K_D q̇` |
//!
//! Friction `f` (paper Eq. 2) is evaluated at the desired or the measured velocity
//! ([`FrictionVelocity`]) with a smoothed sign ([`FrictionConfig`]); commands are saturated at
//! [`JointParams::torque_limit`] and counted ([`Saturation`]). Helpers: the joint-velocity
//! [`KinematicKalmanFilter`] and the paper's test trajectory [`PaperTrajectory`].

use protocol::record::JointData;

mod controller;
mod error;
mod friction;
mod gains;
mod hold;
mod inverse_dynamics;
pub mod kalman;
pub mod motion;
mod passivity;
mod pid;
mod saturation;
pub mod trajectory;

pub use controller::{Controller, Measured, Reference};
pub use error::ControlError;
pub use friction::{FrictionConfig, FrictionInit, FrictionVelocity};
pub use gains::{AdaptationGains, IdGains, PAPER_OMEGA_N, PAPER_PB_GAIN, PAPER_ZETA, PbGains};
pub use hold::GravityHold;
pub use inverse_dynamics::InverseDynamics;
pub use kalman::{KalmanTuning, KinematicKalmanFilter};
pub use motion::{Motion, MotionError, SplineTable};
pub use passivity::PassivityBased;
pub use pid::{DecentralizedPid, PidAxisGains, PidTuning};
pub use saturation::Saturation;
pub use trajectory::PaperTrajectory;

/// What a model-based controller needs from the arm's model.
///
/// Implementations hold their own preallocated workspace, hence `&mut self`; no method allocates.
pub trait ArmDynamics {
    /// Number of joints N.
    fn dof(&self) -> usize;

    /// Modified Newton-Euler without friction (`docs/synthesis.md` §5, De Luca & Ferrajoli):
    /// `tau = M(q) ddq + C(q, dq) dq_ref + g(q)`, where `M` includes the reflected rotor inertia
    /// `k_r² I_m` on its diagonal and `C` is the factorization that makes `Ṁ − 2C` skew-symmetric.
    /// `dq_ref = dq` gives the standard RNEA. Units: rad, rad/s, rad/s², N·m (m, N for prismatic).
    /// All slices have length [`ArmDynamics::dof`].
    fn inverse_dynamics(
        &mut self,
        q: &[f64],
        dq: &[f64],
        dq_ref: &[f64],
        ddq: &[f64],
        tau: &mut [f64],
    );

    /// Gravity torques `g(q)`, N·m.
    fn gravity(&mut self, q: &[f64], tau: &mut [f64]);
}

/// Per-joint data a controller needs besides the rigid-body model (from the joint's record).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointParams {
    /// Nominal viscous friction β_v (paper Eq. 2), N·m·s/rad.
    pub viscous: f64,
    /// Nominal Coulomb friction β_c (paper Eq. 2), N·m.
    pub coulomb: f64,
    /// Torque limit magnitude, N·m: commands are saturated to ±this.
    pub torque_limit: f64,
    /// Reflected actuator inertia `k_r² I_m`, kg·m² (the inertia a decentralized PID is tuned on).
    pub reflected_inertia: f64,
}

impl JointParams {
    /// Parameters of one joint, widened from the record's `f32` storage.
    pub fn from_joint_data(j: &JointData) -> Self {
        let kr = f64::from(j.gear_ratio);
        JointParams {
            viscous: f64::from(j.viscous_friction),
            coulomb: f64::from(j.coulomb_friction),
            torque_limit: f64::from(j.torque_limit),
            reflected_inertia: kr * kr * f64::from(j.rotor_inertia),
        }
    }
}
