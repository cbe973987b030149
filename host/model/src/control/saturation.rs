//! Symmetric torque saturation `|τ_i| ≤ τ_max,i` with counts of saturated cycles.

use super::error::ControlError;

/// Torque limits of all joints and how often each one was hit.
#[derive(Clone, Debug, PartialEq)]
pub struct Saturation {
    limits: Vec<f64>,
    per_joint: Vec<u64>,
    cycles: u64,
    saturated_cycles: u64,
    last: usize,
}

impl Saturation {
    /// Limits in N·m (N for prismatic joints), one per joint; each must be positive (may be +∞).
    pub fn new(limits: Vec<f64>) -> Result<Self, ControlError> {
        if let Some(joint) = limits.iter().position(|l| l.is_nan() || *l <= 0.0) {
            return Err(ControlError::Parameter {
                what: "torque_limit",
                joint,
                value: limits[joint],
                requirement: "must be positive",
            });
        }
        let n = limits.len();
        Ok(Saturation {
            limits,
            per_joint: vec![0; n],
            cycles: 0,
            saturated_cycles: 0,
            last: 0,
        })
    }

    /// Clamps `tau` into `out` and updates the counters. Both slices have one entry per joint.
    pub fn apply(&mut self, tau: &[f64], out: &mut [f64]) {
        let mut hit = 0;
        for (((o, &t), &l), count) in out
            .iter_mut()
            .zip(tau)
            .zip(&self.limits)
            .zip(self.per_joint.iter_mut())
        {
            if t > l || t < -l {
                hit += 1;
                *count += 1;
            }
            *o = t.clamp(-l, l);
        }
        self.cycles += 1;
        if hit > 0 {
            self.saturated_cycles += 1;
        }
        self.last = hit;
    }

    /// Whether `tau` of joint `i` exceeds its limit.
    #[inline]
    pub fn exceeds(&self, i: usize, tau: f64) -> bool {
        tau.abs() > self.limits[i]
    }

    /// Torque limits, N·m.
    pub fn limits(&self) -> &[f64] {
        &self.limits
    }

    /// Per joint: number of cycles in which that joint's command was clamped.
    pub fn saturated_cycles_per_joint(&self) -> &[u64] {
        &self.per_joint
    }

    /// Number of cycles in which at least one joint was clamped.
    pub fn saturated_cycles(&self) -> u64 {
        self.saturated_cycles
    }

    /// Number of cycles run since construction or [`Self::reset`].
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Number of joints clamped in the last cycle.
    pub fn last_saturated_joints(&self) -> usize {
        self.last
    }

    /// Zeroes the counters.
    pub fn reset(&mut self) {
        self.per_joint.iter_mut().for_each(|c| *c = 0);
        self.cycles = 0;
        self.saturated_cycles = 0;
        self.last = 0;
    }
}
