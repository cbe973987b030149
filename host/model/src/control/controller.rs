//! The [`Controller`] trait every control law implements, and its per-cycle inputs.

use super::ArmDynamics;
use super::error::{ControlError, check_finite, check_len};
use super::saturation::Saturation;

/// The measured (or estimated) joint state a control law acts on. Units: rad, rad/s (m, m/s for prismatic joints).
#[derive(Clone, Copy, Debug)]
pub struct Measured<'a> {
    /// Joint positions q.
    pub q: &'a [f64],
    /// Joint velocities q̇ (e.g. from [`super::KinematicKalmanFilter`]).
    pub dq: &'a [f64],
}

/// Desired trajectory sample. Units: rad, rad/s, rad/s² (m, m/s, m/s² for prismatic joints).
#[derive(Clone, Copy, Debug)]
pub struct Reference<'a> {
    /// Desired positions q_d.
    pub q: &'a [f64],
    /// Desired velocities q̇_d.
    pub dq: &'a [f64],
    /// Desired accelerations q̈_d.
    pub ddq: &'a [f64],
}

/// One control law. `update` computes one cycle; it allocates nothing (all buffers are sized
/// from `dof` at construction) and does no I/O.
///
/// The trait is dyn-compatible, so a CLI can pick a law at run time (`Box<dyn Controller>`).
pub trait Controller {
    /// Number of joints the controller was built for.
    fn dof(&self) -> usize;

    /// One control cycle: reads the state, the reference and the model, writes the saturated
    /// joint torques (N·m) into `tau_out`. `dt` is the cycle time in s (used by integrators
    /// and adaptive laws). On error nothing is written and no state changes.
    fn update(
        &mut self,
        dynamics: &mut dyn ArmDynamics,
        state: &Measured<'_>,
        reference: &Reference<'_>,
        dt: f64,
        tau_out: &mut [f64],
    ) -> Result<(), ControlError>;

    /// Back to the state right after construction: integrators, estimates and counters.
    fn reset(&mut self);

    /// Torque limits and saturation counters.
    fn saturation(&self) -> &Saturation;

    /// Current friction estimate `[β̂_v, β̂_c]` per joint for adaptive laws (PBAFC), else `None`.
    fn friction_estimate(&self) -> Option<&[[f64; 2]]> {
        None
    }

    /// Short name (`"id"`, `"pb"`, `"pbafc"`, `"pid"`, `"hold"`).
    fn name(&self) -> &'static str;
}

/// Validates one cycle's inputs (lengths, finiteness, `dt`, model dof).
pub(crate) fn check_cycle(
    dof: usize,
    model_dof: Option<usize>,
    state: &Measured<'_>,
    reference: &Reference<'_>,
    dt: f64,
    tau_out: &[f64],
) -> Result<(), ControlError> {
    if let Some(got) = model_dof
        && got != dof
    {
        return Err(ControlError::ModelDof { expected: dof, got });
    }
    if !(dt.is_finite() && dt > 0.0) {
        return Err(ControlError::TimeStep(dt));
    }
    check_finite("state.q", state.q, dof)?;
    check_finite("state.dq", state.dq, dof)?;
    check_finite("reference.q", reference.q, dof)?;
    check_finite("reference.dq", reference.dq, dof)?;
    check_finite("reference.ddq", reference.ddq, dof)?;
    check_len("tau_out", tau_out, dof)
}
