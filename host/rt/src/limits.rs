//! The bus process's joint-limit check: every running cycle the sampled joint state is held
//! against the records' position and velocity limits; a joint beyond one safe-stops the arm
//! (`ArmEvent::SafeStopLimit`) naming the joint, the limit, its value and the measured value.
//! Sans-IO (no clock, no ports): the bus-cycle loop feeds it each sample.
//!
//! The host stops *before* the firmware has to: it stops the moment a measured value is beyond a
//! record limit (margin 0), while the module firmware refuses outward torque from the limit on and
//! faults only at the limit plus its margin (`firmware::drive`: 5 % of the range, at most 0.1 rad;
//! 10 % of the velocity limit, at least 0.05 rad/s). Both layers read the same record fields (`lower_limit`,
//! `upper_limit`, `velocity_limit`), so the host's check is the firmware's without the margin.
//!
//! Recovery: an arm enabled while a joint is beyond a position limit (e.g. after a fault) may be
//! brought back: that joint is stopped only if it goes further out than at the enable by
//! [`RECOVERY_SLACK`], until it is back inside; its velocity limit holds throughout.
//!
//! Positions are the raw joint coordinate q (rad, m for prismatic joints; without δ^J), velocities
//! rad/s (m/s), as [`super::payload::JointState`] carries them.

use protocol::emcy::JointLimit;
use protocol::record::ModuleRecord;

use super::payload::MAX_JOINTS;

/// In recovery, how much further out than at the enable a joint may go before the host stops it,
/// rad (m). Smaller than the firmware's smallest useful margin on a normal joint.
pub const RECOVERY_SLACK: f64 = 0.005;

/// One joint's limits, from its record.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    /// Lower position limit, rad (m).
    pub lower: f64,
    /// Upper position limit, rad (m).
    pub upper: f64,
    /// Velocity limit magnitude, rad/s (m/s).
    pub velocity: f64,
}

/// A limit the host found exceeded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LimitViolation {
    /// Joint number, 1-based, base first.
    pub joint: usize,
    /// Which limit.
    pub limit: JointLimit,
    /// The limit's value (signed: `-velocity_limit` for [`JointLimit::VelocityNegative`]), rad,
    /// m, rad/s or m/s.
    pub limit_value: f64,
    /// The measured value (q or q̇).
    pub measured: f64,
}

impl std::fmt::Display for LimitViolation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "joint {}: {} = {} is beyond its {} {}",
            self.joint,
            if self.limit.is_position() { "q" } else { "dq" },
            self.measured,
            self.limit.name(),
            // The record stores f32: its shortest form (0.05, not 0.0500000007…).
            self.limit_value as f32,
        )
    }
}

/// The per-cycle limit check of one arm (module docs).
#[derive(Clone, Debug)]
pub struct LimitMonitor {
    n: usize,
    limits: [JointLimits; MAX_JOINTS],
    /// Per joint, in recovery from a position limit: the limit and the largest excursion allowed.
    recovery: [Option<(JointLimit, f64)>; MAX_JOINTS],
    enabled: bool,
}

impl LimitMonitor {
    /// The limits of the joint records among `records` (chain order; links are skipped), at
    /// most [`MAX_JOINTS`] joints (more are an error naming the count).
    pub fn from_records(records: &[ModuleRecord]) -> anyhow::Result<LimitMonitor> {
        let joints: Vec<JointLimits> = records
            .iter()
            .filter_map(|r| r.joint())
            .map(|j| JointLimits {
                lower: f64::from(j.joint.lower_limit),
                upper: f64::from(j.joint.upper_limit),
                velocity: f64::from(j.joint.velocity_limit),
            })
            .collect();
        LimitMonitor::new(&joints)
    }

    /// A monitor of `joints` (base first).
    pub fn new(joints: &[JointLimits]) -> anyhow::Result<LimitMonitor> {
        if joints.len() > MAX_JOINTS {
            anyhow::bail!(
                "{} joints, the limit check carries at most {MAX_JOINTS}",
                joints.len()
            );
        }
        let mut limits = [JointLimits {
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
            velocity: f64::INFINITY,
        }; MAX_JOINTS];
        limits[..joints.len()].copy_from_slice(joints);
        Ok(LimitMonitor {
            n: joints.len(),
            limits,
            recovery: [None; MAX_JOINTS],
            enabled: true,
        })
    }

    /// Turns the check off (`modrob bus --no-limit-check`, for showing the firmware layer alone)
    /// or on.
    pub fn set_enabled(&mut self, on: bool) {
        self.enabled = on;
    }

    /// Whether the check is on.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Number of joints checked.
    pub fn dof(&self) -> usize {
        self.n
    }

    /// The limits of joint `j` (0-based).
    pub fn limits(&self, j: usize) -> Option<&JointLimits> {
        self.limits[..self.n].get(j)
    }

    /// The arm was enabled with joint positions `q`: joints beyond a position limit start in
    /// recovery (module docs).
    pub fn on_enable(&mut self, q: &[f64]) {
        let n = self.n.min(q.len());
        for ((r, l), q) in self.recovery[..n].iter_mut().zip(&self.limits[..n]).zip(q) {
            *r = position_excursion(l, *q).map(|(lim, x)| (lim, x + RECOVERY_SLACK));
        }
    }

    /// Checks one running cycle's sample (`q`, `dq`: at least [`Self::dof`] entries; shorter
    /// slices check what they hold). The first violation, base first, position before velocity.
    /// A non-finite value is a violation of the limit it cannot be shown to respect.
    pub fn check(&mut self, q: &[f64], dq: &[f64]) -> Option<LimitViolation> {
        if !self.enabled {
            return None;
        }
        for j in 0..self.n.min(q.len()).min(dq.len()) {
            let l = &self.limits[j];
            let v = |limit: JointLimit, limit_value: f64, measured: f64| LimitViolation {
                joint: j + 1,
                limit,
                limit_value,
                measured,
            };
            if q[j].is_nan() {
                return Some(v(JointLimit::PositionUpper, l.upper, q[j]));
            }
            match (position_excursion(l, q[j]), self.recovery[j]) {
                (Some((lim, x)), Some((rl, bound))) if lim == rl => {
                    if x > bound {
                        return Some(v(lim, limit_value(l, lim), q[j]));
                    }
                }
                (Some((lim, _)), _) => {
                    self.recovery[j] = None;
                    return Some(v(lim, limit_value(l, lim), q[j]));
                }
                (None, _) => self.recovery[j] = None,
            }
            if dq[j].is_nan() {
                return Some(v(JointLimit::VelocityPositive, l.velocity, dq[j]));
            }
            if dq[j] > l.velocity {
                return Some(v(JointLimit::VelocityPositive, l.velocity, dq[j]));
            }
            if dq[j] < -l.velocity {
                return Some(v(JointLimit::VelocityNegative, -l.velocity, dq[j]));
            }
        }
        None
    }
}

fn limit_value(l: &JointLimits, lim: JointLimit) -> f64 {
    match lim {
        JointLimit::PositionUpper => l.upper,
        JointLimit::PositionLower => l.lower,
        JointLimit::VelocityPositive => l.velocity,
        JointLimit::VelocityNegative => -l.velocity,
    }
}

fn position_excursion(l: &JointLimits, q: f64) -> Option<(JointLimit, f64)> {
    if q > l.upper {
        Some((JointLimit::PositionUpper, q - l.upper))
    } else if q < l.lower {
        Some((JointLimit::PositionLower, l.lower - q))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tight() -> LimitMonitor {
        let j = JointLimits {
            lower: -0.05,
            upper: 0.05,
            velocity: 0.01,
        };
        let wide = JointLimits {
            lower: -3.0,
            upper: 3.0,
            velocity: 1.5,
        };
        LimitMonitor::new(&[wide, j]).unwrap()
    }

    #[test]
    fn inside_every_limit_nothing_happens() {
        let mut m = tight();
        assert_eq!(m.check(&[2.9, 0.05], &[-1.5, 0.01]), None);
        assert_eq!(m.check(&[-3.0, -0.05], &[1.5, -0.01]), None);
    }

    #[test]
    fn a_position_beyond_a_limit_names_joint_limit_and_value() {
        let mut m = tight();
        let v = m.check(&[0.0, 0.0501], &[0.0, 0.0]).unwrap();
        assert_eq!(
            v,
            LimitViolation {
                joint: 2,
                limit: JointLimit::PositionUpper,
                limit_value: 0.05,
                measured: 0.0501
            }
        );
        assert_eq!(
            v.to_string(),
            "joint 2: q = 0.0501 is beyond its upper_limit 0.05"
        );
        let v = m.check(&[-3.2, 0.0], &[0.0, 0.0]).unwrap();
        assert_eq!(
            (v.joint, v.limit, v.limit_value, v.measured),
            (1, JointLimit::PositionLower, -3.0, -3.2)
        );
    }

    #[test]
    fn a_velocity_beyond_the_limit_stops_both_signs() {
        let mut m = tight();
        let v = m.check(&[0.0, 0.0], &[0.0, 0.011]).unwrap();
        assert_eq!(
            (v.joint, v.limit, v.limit_value),
            (2, JointLimit::VelocityPositive, 0.01)
        );
        let v = m.check(&[0.0, 0.0], &[-1.6, 0.0]).unwrap();
        assert_eq!(
            (v.joint, v.limit, v.limit_value, v.measured),
            (1, JointLimit::VelocityNegative, -1.5, -1.6)
        );
        assert_eq!(
            v.to_string(),
            "joint 1: dq = -1.6 is beyond its -velocity_limit -1.5"
        );
    }

    #[test]
    fn non_finite_samples_are_violations() {
        let mut m = tight();
        assert!(m.check(&[f64::NAN, 0.0], &[0.0, 0.0]).is_some());
        assert!(m.check(&[0.0, 0.0], &[0.0, f64::NAN]).is_some());
        assert!(m.check(&[f64::INFINITY, 0.0], &[0.0, 0.0]).is_some());
    }

    #[test]
    fn enabled_beyond_a_limit_the_joint_may_come_back_but_not_go_further() {
        let mut m = tight();
        m.on_enable(&[0.0, 0.08]);
        assert_eq!(m.check(&[0.0, 0.08], &[0.0, -0.005]), None);
        assert_eq!(
            m.check(&[0.0, 0.084], &[0.0, 0.0]),
            None,
            "within the slack"
        );
        let v = m.check(&[0.0, 0.086], &[0.0, 0.0]).unwrap();
        assert_eq!((v.joint, v.limit), (2, JointLimit::PositionUpper));
        // Back inside ends the recovery: the limit itself holds again.
        m.on_enable(&[0.0, 0.08]);
        assert_eq!(m.check(&[0.0, 0.04], &[0.0, 0.0]), None);
        assert!(m.check(&[0.0, 0.06], &[0.0, 0.0]).is_some());
        // The velocity limit holds during recovery.
        m.on_enable(&[0.0, 0.08]);
        assert!(m.check(&[0.0, 0.07], &[0.0, -0.02]).is_some());
    }

    #[test]
    fn links_are_skipped_and_joints_numbered_from_the_base() {
        let recs = modrob_records::characterization::load_assembly(
            &modrob_records::default_modules(),
            "I",
        )
        .unwrap();
        let m = LimitMonitor::from_records(&recs).unwrap();
        assert_eq!(m.dof(), 6);
        let l = m.limits(0).unwrap();
        assert!((l.upper - std::f64::consts::PI).abs() < 1e-6, "{l:?}");
        assert!((l.velocity - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
    }

    #[test]
    fn a_disabled_monitor_reports_nothing() {
        let mut m = tight();
        m.set_enabled(false);
        assert_eq!(m.check(&[9.0, 9.0], &[9.0, 9.0]), None);
    }
}
