//! Errors of controller construction and of one control cycle.

use thiserror::Error;

/// What went wrong when building a controller or running one cycle.
///
/// A cycle that returns an error has written nothing to `tau_out` and changed no controller state
/// (integrators, friction estimates, saturation counters): nothing is half-applied.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum ControlError {
    /// A per-joint slice has the wrong length.
    #[error("{what} has {got} entries, expected {expected} (one per joint)")]
    Dimension {
        /// Which input (e.g. `"state.q"`, `"gains.kp"`).
        what: &'static str,
        /// The controller's number of joints.
        expected: usize,
        /// The slice's length.
        got: usize,
    },
    /// A measured or reference value is NaN or infinite.
    #[error("{what}[{joint}] is not finite ({value})")]
    NonFinite {
        /// Which input (e.g. `"state.dq"`).
        what: &'static str,
        /// Joint index, 0 = base.
        joint: usize,
        /// The offending value.
        value: f64,
    },
    /// The cycle time is not a positive finite number of seconds.
    #[error("time step dt = {0} s is not positive and finite")]
    TimeStep(f64),
    /// A gain or joint parameter is out of range.
    #[error("{what} of joint {joint} is {value}, {requirement}")]
    Parameter {
        /// Which parameter (e.g. `"kp"`, `"torque_limit"`).
        what: &'static str,
        /// Joint index, 0 = base.
        joint: usize,
        /// The offending value.
        value: f64,
        /// What it must be (e.g. `"must be positive and finite"`).
        requirement: &'static str,
    },
    /// The model's number of joints differs from the controller's.
    #[error("model has {got} joints, controller was built for {expected}")]
    ModelDof {
        /// The controller's number of joints.
        expected: usize,
        /// [`crate::control::ArmDynamics::dof`] of the model passed in.
        got: usize,
    },
}

/// Checks that `values` has `dof` entries.
pub(crate) fn check_len(
    what: &'static str,
    values: &[f64],
    dof: usize,
) -> Result<(), ControlError> {
    if values.len() == dof {
        Ok(())
    } else {
        Err(ControlError::Dimension {
            what,
            expected: dof,
            got: values.len(),
        })
    }
}

/// Checks that `values` has `dof` entries, all finite.
pub(crate) fn check_finite(
    what: &'static str,
    values: &[f64],
    dof: usize,
) -> Result<(), ControlError> {
    check_len(what, values, dof)?;
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(joint) => Err(ControlError::NonFinite {
            what,
            joint,
            value: values[joint],
        }),
    }
}

/// Checks that every entry of a per-joint gain vector is positive and finite.
pub(crate) fn check_positive(
    what: &'static str,
    values: &[f64],
    dof: usize,
) -> Result<(), ControlError> {
    check_len(what, values, dof)?;
    match values.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
        None => Ok(()),
        Some(joint) => Err(ControlError::Parameter {
            what,
            joint,
            value: values[joint],
            requirement: "must be positive and finite",
        }),
    }
}

/// Checks that every entry of a per-joint gain vector is non-negative and finite.
pub(crate) fn check_non_negative(
    what: &'static str,
    values: &[f64],
    dof: usize,
) -> Result<(), ControlError> {
    check_len(what, values, dof)?;
    match values.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
        None => Ok(()),
        Some(joint) => Err(ControlError::Parameter {
            what,
            joint,
            value: values[joint],
            requirement: "must be non-negative and finite",
        }),
    }
}
