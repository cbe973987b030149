//! What the arm is commanded to do: the reference `q_d(t), q̇_d(t), q̈_d(t)` (rad, rad/s, rad/s²;
//! m for prismatic joints), `t` in s since the arm started running.
//!
//! | motion | reference |
//! |---|---|
//! | [`Motion::Paper`] | `q₀ + ρ sin(πt/10) sin(πt/5)` (paper §V), `q₀` = position at start |
//! | [`Motion::Hold`] | `q₀`, zero velocity and acceleration |
//! | [`Motion::Goto`] | minimum-jerk `q₀ + (q_f − q₀) s(t/T)`, `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`, then `q_f` |
//! | [`Motion::Table`] | a table of absolute positions, a clamped cubic spline through them (C², zero velocity at both ends), then the last row |
//!
//! Sampling allocates nothing (the spline's coefficients are computed at construction).
//! [`check_limits`] walks a motion at 1 ms against the records' position, velocity and torque
//! limits (torque from the model's inverse dynamics plus the nominal friction of paper Eq. 2)
//! before anything is enabled, naming the first row (or time) and joint beyond a limit.

use super::trajectory::PaperTrajectory;
use crate::arm::{Model, Workspace};

/// Largest number of rows of a trajectory table (one hour at 1 kHz would be 3.6 M; a table is
/// interpolated, so its rows are waypoints).
pub const MAX_ROWS: usize = 1_000_000;
/// Largest table file read, bytes.
pub const MAX_TABLE_BYTES: u64 = 64 * 1024 * 1024;
/// How far the arm may be from a table's first row when it starts, rad (m).
pub const START_TOLERANCE: f64 = 0.01;
/// Step at which [`check_limits`] samples a motion, s.
pub const CHECK_STEP_S: f64 = 0.001;

/// A commanded motion.
#[derive(Clone, Debug, PartialEq)]
pub enum Motion {
    /// The paper's test trajectory from the start position.
    Paper(PaperTrajectory),
    /// Stay at the start position.
    Hold,
    /// Minimum-jerk move from the start position to `target` in `duration_s`, then hold it.
    Goto {
        /// Target positions, rad (m).
        target: Vec<f64>,
        /// Duration of the move, s (> 0).
        duration_s: f64,
    },
    /// Absolute positions of a table, spline-interpolated.
    Table(SplineTable),
}

/// Why a motion cannot be commanded.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MotionError {
    /// A table line that is not a row of numbers.
    #[error("{what} line {line}, column {column}: {reason}")]
    Parse {
        what: String,
        line: usize,
        column: usize,
        reason: String,
    },
    /// Rows in the wrong shape or order.
    #[error("{what}: {reason}")]
    Table { what: String, reason: String },
    /// A value for another number of joints than the arm has.
    #[error("{what} has {got} joint values, the arm has {expected} joints")]
    Joints {
        what: String,
        got: usize,
        expected: usize,
    },
    /// A limit the motion goes beyond.
    #[error(
        "{at}: joint {joint} {quantity} {value:.4} beyond the record's {limit_name} {limit:.4} (module {module}, serial {serial})"
    )]
    Limit {
        at: String,
        joint: usize,
        module: String,
        serial: u32,
        quantity: &'static str,
        value: f64,
        limit_name: &'static str,
        limit: f64,
    },
    /// The arm is not where a table starts.
    #[error(
        "joint {joint} is at {actual:.4}, the trajectory starts at {first:.4} (more than {tolerance} apart): move there first (--goto)"
    )]
    Start {
        joint: usize,
        actual: f64,
        first: f64,
        tolerance: f64,
    },
}

impl Motion {
    /// Number of joints the motion is for, if it fixes one.
    pub fn dof(&self) -> Option<usize> {
        match self {
            Motion::Paper(p) => Some(p.dof()),
            Motion::Hold => None,
            Motion::Goto { target, .. } => Some(target.len()),
            Motion::Table(t) => Some(t.dof()),
        }
    }

    /// How long the motion moves, s (after it, the reference stands still); the paper's
    /// trajectory is periodic (20 s) and reported as one period.
    pub fn duration_s(&self) -> f64 {
        match self {
            Motion::Paper(_) => 20.0,
            Motion::Hold => 0.0,
            Motion::Goto { duration_s, .. } => *duration_s,
            Motion::Table(t) => t.duration_s(),
        }
    }

    /// Whether the reference depends on the start position (all but a table).
    pub fn relative(&self) -> bool {
        !matches!(self, Motion::Table(_))
    }

    /// Writes `q_d(t)`, `q̇_d(t)`, `q̈_d(t)` for the arm started at `q0`. Slices of the arm's
    /// joint count; allocates nothing.
    pub fn sample(&self, t: f64, q0: &[f64], q: &mut [f64], dq: &mut [f64], ddq: &mut [f64]) {
        match self {
            Motion::Paper(p) => {
                p.sample(t, q, dq, ddq);
                for (q, q0) in q.iter_mut().zip(q0) {
                    *q += q0;
                }
            }
            Motion::Hold => {
                q.copy_from_slice(&q0[..q.len()]);
                dq.fill(0.0);
                ddq.fill(0.0);
            }
            Motion::Goto { target, duration_s } => {
                let tt = *duration_s;
                let tau = (t / tt).clamp(0.0, 1.0);
                let (t2, t3) = (tau * tau, tau * tau * tau);
                let s = 10.0 * t3 - 15.0 * t3 * tau + 6.0 * t3 * t2;
                let (ds, dds) = if t < tt {
                    (
                        (30.0 * t2 - 60.0 * t3 + 30.0 * t2 * t2) / tt,
                        (60.0 * tau - 180.0 * t2 + 120.0 * t3) / (tt * tt),
                    )
                } else {
                    (0.0, 0.0)
                };
                for j in 0..q.len() {
                    let d = target[j] - q0[j];
                    q[j] = q0[j] + d * s;
                    dq[j] = d * ds;
                    ddq[j] = d * dds;
                }
            }
            Motion::Table(tab) => tab.sample(t, q, dq, ddq),
        }
    }
}

/// A table of joint positions over time with a clamped cubic spline per joint.
#[derive(Clone, Debug, PartialEq)]
pub struct SplineTable {
    /// Row times, s, from 0, strictly increasing.
    t: Vec<f64>,
    /// Positions, row-major: `q[row * n + j]`.
    q: Vec<f64>,
    /// Second derivatives at the rows, same layout.
    m: Vec<f64>,
    n: usize,
}

impl SplineTable {
    /// A spline through `rows` (time s, then one position per joint), with zero velocity at the
    /// first and the last row. Times must start at 0 and increase strictly; `what` names the
    /// source in errors.
    pub fn new(what: &str, rows: &[Vec<f64>]) -> Result<SplineTable, MotionError> {
        let err = |reason: String| MotionError::Table {
            what: what.to_owned(),
            reason,
        };
        if rows.len() < 2 {
            return Err(err(format!(
                "{} row(s): a trajectory needs at least 2",
                rows.len()
            )));
        }
        let n = rows[0].len().saturating_sub(1);
        if n == 0 {
            return Err(err(
                "a row needs a time and at least one joint position".into()
            ));
        }
        let mut t = Vec::with_capacity(rows.len());
        let mut q = Vec::with_capacity(rows.len() * n);
        for (i, r) in rows.iter().enumerate() {
            if r.len() != n + 1 {
                return Err(err(format!(
                    "row {} has {} values, the first has {}",
                    i + 1,
                    r.len(),
                    n + 1
                )));
            }
            if let Some(c) = r.iter().position(|x| !x.is_finite()) {
                return Err(err(format!("row {}, value {}: not finite", i + 1, c + 1)));
            }
            if i == 0 && r[0] != 0.0 {
                return Err(err(format!("the first row's time is {} s, not 0", r[0])));
            }
            if i > 0 && r[0] <= t[i - 1] {
                return Err(err(format!(
                    "row {}: time {} s does not follow {} s",
                    i + 1,
                    r[0],
                    t[i - 1]
                )));
            }
            t.push(r[0]);
            q.extend_from_slice(&r[1..]);
        }
        let m = clamped_second_derivatives(&t, &q, n);
        Ok(SplineTable { t, q, m, n })
    }

    /// Joints.
    pub fn dof(&self) -> usize {
        self.n
    }

    /// Time of the last row, s.
    pub fn duration_s(&self) -> f64 {
        self.t[self.t.len() - 1]
    }

    /// Positions of the first row.
    pub fn first(&self) -> &[f64] {
        &self.q[..self.n]
    }

    /// The 1-based row at which the interval containing `t` starts.
    pub fn row_at(&self, t: f64) -> usize {
        self.interval(t) + 1
    }

    fn interval(&self, t: f64) -> usize {
        let k = self.t.partition_point(|&ti| ti <= t);
        k.saturating_sub(1).min(self.t.len() - 2)
    }

    /// Positions, velocities and accelerations at `t` (clamped to the table's span; after the
    /// last row the last position at rest).
    pub fn sample(&self, t: f64, q: &mut [f64], dq: &mut [f64], ddq: &mut [f64]) {
        let n = self.n;
        if t >= self.duration_s() {
            let last = self.t.len() - 1;
            q.copy_from_slice(&self.q[last * n..last * n + q.len()]);
            dq.fill(0.0);
            ddq.fill(0.0);
            return;
        }
        let t = t.max(0.0);
        let k = self.interval(t);
        let h = self.t[k + 1] - self.t[k];
        let a = (self.t[k + 1] - t) / h;
        let b = (t - self.t[k]) / h;
        for j in 0..q.len() {
            let (y0, y1) = (self.q[k * n + j], self.q[(k + 1) * n + j]);
            let (m0, m1) = (self.m[k * n + j], self.m[(k + 1) * n + j]);
            q[j] = a * y0 + b * y1 + ((a * a * a - a) * m0 + (b * b * b - b) * m1) * h * h / 6.0;
            dq[j] = (y1 - y0) / h - (3.0 * a * a - 1.0) / 6.0 * h * m0
                + (3.0 * b * b - 1.0) / 6.0 * h * m1;
            ddq[j] = a * m0 + b * m1;
        }
    }
}

/// Second derivatives of the cubic spline through `(t_i, y_i)` per joint with `y'(t_0) =
/// y'(t_last) = 0` (the tridiagonal system of the clamped spline, Thomas algorithm).
fn clamped_second_derivatives(t: &[f64], y: &[f64], n: usize) -> Vec<f64> {
    let rows = t.len();
    let mut m = vec![0.0; rows * n];
    let mut c = vec![0.0; rows];
    let mut d = vec![0.0; rows];
    for j in 0..n {
        let yy = |i: usize| y[i * n + j];
        // Row i: h_{i-1} M_{i-1} + 2(h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (Δ_i − Δ_{i-1}),
        // ends: 2 h_0 M_0 + h_0 M_1 = 6 Δ_0, h_{n-1} M_{n-2} + 2 h_{n-1} M_{n-1} = −6 Δ_{n-1}.
        let h = |i: usize| t[i + 1] - t[i];
        let slope = |i: usize| (yy(i + 1) - yy(i)) / h(i);
        for i in 0..rows {
            let (lo, diag, up, rhs) = if i == 0 {
                (0.0, 2.0 * h(0), h(0), 6.0 * slope(0))
            } else if i == rows - 1 {
                (h(i - 1), 2.0 * h(i - 1), 0.0, -6.0 * slope(i - 1))
            } else {
                (
                    h(i - 1),
                    2.0 * (h(i - 1) + h(i)),
                    h(i),
                    6.0 * (slope(i) - slope(i - 1)),
                )
            };
            if i == 0 {
                c[i] = up / diag;
                d[i] = rhs / diag;
            } else {
                let den = diag - lo * c[i - 1];
                c[i] = up / den;
                d[i] = (rhs - lo * d[i - 1]) / den;
            }
        }
        for i in (0..rows).rev() {
            let next = if i + 1 < rows {
                m[(i + 1) * n + j]
            } else {
                0.0
            };
            m[i * n + j] = d[i] - c[i] * next;
        }
    }
    m
}

/// Reads a trajectory table: CSV, one row per line, `t_s,q1,…,qN` (rad; m for prismatic
/// joints); an optional first line of column names; `#` comments and blank lines skipped.
/// `what` names the source in errors (file name).
pub fn parse_table(what: &str, text: &str) -> Result<SplineTable, MotionError> {
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut header_seen = false;
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = l.split(',').map(str::trim).collect();
        if rows.is_empty() && !header_seen && fields[0].parse::<f64>().is_err() {
            header_seen = true;
            continue;
        }
        if rows.len() == MAX_ROWS {
            return Err(MotionError::Table {
                what: what.to_owned(),
                reason: format!("more than {MAX_ROWS} rows"),
            });
        }
        let mut row = Vec::with_capacity(fields.len());
        for (c, f) in fields.iter().enumerate() {
            let v: f64 = f.parse().map_err(|_| MotionError::Parse {
                what: what.to_owned(),
                line: line_no,
                column: c + 1,
                reason: format!("{f:?} is not a number"),
            })?;
            if !v.is_finite() {
                return Err(MotionError::Parse {
                    what: what.to_owned(),
                    line: line_no,
                    column: c + 1,
                    reason: format!("{f:?} is not finite"),
                });
            }
            row.push(v);
        }
        rows.push(row);
    }
    SplineTable::new(what, &rows)
}

/// Refuses a table that does not start where the arm is.
pub fn check_start(table: &SplineTable, q: &[f64]) -> Result<(), MotionError> {
    for (j, (first, actual)) in table.first().iter().zip(q).enumerate() {
        if (first - actual).abs() > START_TOLERANCE {
            return Err(MotionError::Start {
                joint: j + 1,
                actual: *actual,
                first: *first,
                tolerance: START_TOLERANCE,
            });
        }
    }
    Ok(())
}

/// Walks `motion` from `q0` every [`CHECK_STEP_S`] up to its duration and refuses the first
/// sample beyond a record limit. The paper's trajectory has no end: it is walked for one 20 s
/// period, or up to `horizon_s` if that is shorter (the controller stops then); a move or a
/// table is always walked whole (its end is what was asked for). The limits: position outside
/// `[lower, upper]`, `|q̇_d|` above the velocity limit, or the torque the model needs
/// (`M q̈_d + C q̇_d + g` plus the nominal friction `β_v q̇_d + β_c sign q̇_d`) above the torque
/// limit. Joints numbered from 1. Allocates (not a real-time path).
pub fn check_limits(
    model: &Model,
    motion: &Motion,
    q0: &[f64],
    horizon_s: Option<f64>,
) -> Result<(), MotionError> {
    let n = model.dof();
    let what = match motion {
        Motion::Paper(_) => "the paper's trajectory",
        Motion::Hold => "hold",
        Motion::Goto { .. } => "--goto",
        Motion::Table(_) => "the trajectory",
    };
    if let Some(d) = motion.dof()
        && d != n
    {
        return Err(MotionError::Joints {
            what: what.into(),
            got: d,
            expected: n,
        });
    }
    if q0.len() != n {
        return Err(MotionError::Joints {
            what: "the start position".into(),
            got: q0.len(),
            expected: n,
        });
    }
    let mut ws = Workspace::new(model);
    let (mut q, mut dq, mut ddq, mut tau) =
        (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let end = match (motion, horizon_s) {
        (Motion::Paper(_), Some(h)) => h.min(motion.duration_s()),
        _ => motion.duration_s(),
    };
    let steps = (end / CHECK_STEP_S).ceil() as usize;
    for k in 0..=steps {
        let t = (k as f64 * CHECK_STEP_S).min(end);
        motion.sample(t, q0, &mut q, &mut dq, &mut ddq);
        crate::rnea::rnea(model, &mut ws, &q, &dq, &ddq, &mut tau);
        let at = || match motion {
            Motion::Table(tab) => format!("row {} (t = {t:.3} s)", tab.row_at(t)),
            _ => format!("{what} at t = {t:.3} s"),
        };
        for (j, info) in model.joints().iter().enumerate() {
            let limit = |quantity, value, limit_name, limit| MotionError::Limit {
                at: at(),
                joint: j + 1,
                module: info.name.clone(),
                serial: info.serial,
                quantity,
                value,
                limit_name,
                limit,
            };
            if q[j] < info.lower {
                return Err(limit("position", q[j], "lower limit", info.lower));
            }
            if q[j] > info.upper {
                return Err(limit("position", q[j], "upper limit", info.upper));
            }
            if dq[j].abs() > info.velocity_limit {
                return Err(limit(
                    "velocity",
                    dq[j],
                    "velocity limit",
                    info.velocity_limit,
                ));
            }
            let f = info.viscous * dq[j] + info.coulomb * dq[j].signum() * f64::from(dq[j] != 0.0);
            let needed = tau[j] + f;
            if needed.abs() > info.torque_limit {
                return Err(limit("torque", needed, "torque limit", info.torque_limit));
            }
        }
    }
    Ok(())
}

/// A move time for `--goto` from `q0` to `target` when none is given: the minimum-jerk peak
/// velocity `1.875 |Δq| / T` at half of each joint's velocity limit, at least 1 s.
pub fn goto_duration(model: &Model, q0: &[f64], target: &[f64]) -> f64 {
    model
        .joints()
        .iter()
        .zip(q0.iter().zip(target))
        .map(|(info, (a, b))| 1.875 * (b - a).abs() / (0.5 * info.velocity_limit))
        .fold(1.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(m: &Motion, t: f64, q0: &[f64]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let n = q0.len();
        let (mut q, mut dq, mut ddq) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        m.sample(t, q0, &mut q, &mut dq, &mut ddq);
        (q, dq, ddq)
    }

    #[test]
    fn minimum_jerk_starts_and_ends_at_rest_and_passes_the_midpoint_at_peak_speed() {
        let m = Motion::Goto {
            target: vec![1.0, -2.0],
            duration_s: 2.0,
        };
        let q0 = [0.0, 0.0];
        let (q, dq, ddq) = sample(&m, 0.0, &q0);
        assert_eq!(
            (q, dq, ddq),
            (vec![0.0, 0.0], vec![0.0, 0.0], vec![0.0, 0.0])
        );
        let (q, dq, ddq) = sample(&m, 1.0, &q0);
        // s(½) = 10/8 − 15/16 + 6/32 = ½; s'(½) = 30/4 − 60/8 + 30/16 = 15/8 per T; s''(½) = 0.
        assert!((q[0] - 0.5).abs() < 1e-12 && (q[1] + 1.0).abs() < 1e-12);
        assert!((dq[0] - 1.875 / 2.0).abs() < 1e-12);
        assert!(ddq[0].abs() < 1e-12);
        let (q, dq, ddq) = sample(&m, 3.0, &q0);
        assert_eq!(
            (q, dq, ddq),
            (vec![1.0, -2.0], vec![0.0, 0.0], vec![0.0, 0.0])
        );
    }

    #[test]
    fn the_spline_passes_through_every_row_at_rest_at_both_ends_with_continuous_acceleration() {
        let text = "t_s,q1_rad\n0,0\n1,1\n2,0\n3,0.5\n";
        let tab = parse_table("t.csv", text).unwrap();
        let m = Motion::Table(tab);
        for (t, want) in [(0.0, 0.0), (1.0, 1.0), (2.0, 0.0), (3.0, 0.5)] {
            let (q, _, _) = sample(&m, t, &[9.0]);
            assert!((q[0] - want).abs() < 1e-12, "t {t}: {q:?}");
        }
        assert!(sample(&m, 0.0, &[0.0]).1[0].abs() < 1e-12);
        // The end velocity, approached from inside the last interval.
        assert!(sample(&m, 3.0 - 1e-9, &[0.0]).1[0].abs() < 1e-6);
        // C²: the acceleration is continuous across an interior row.
        let before = sample(&m, 1.0 - 1e-9, &[0.0]).2[0];
        let after = sample(&m, 1.0 + 1e-9, &[0.0]).2[0];
        assert!((before - after).abs() < 1e-6, "{before} vs {after}");
        // Velocity is the derivative of position (central difference).
        let h = 1e-6;
        let d = (sample(&m, 1.7 + h, &[0.0]).0[0] - sample(&m, 1.7 - h, &[0.0]).0[0]) / (2.0 * h);
        assert!((d - sample(&m, 1.7, &[0.0]).1[0]).abs() < 1e-6);
    }

    #[test]
    fn bad_tables_are_refused_naming_line_and_column() {
        let e = parse_table("t.csv", "t,q1\n0,0\n1,abc\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.csv line 3, column 2: \"abc\" is not a number"
        );
        let e = parse_table("t.csv", "0,0\n1,nan\n").unwrap_err();
        assert!(e.to_string().contains("line 2, column 2"), "{e}");
        let e = parse_table("t.csv", "0,0\n0,1\n").unwrap_err();
        assert!(
            e.to_string()
                .contains("row 2: time 0 s does not follow 0 s"),
            "{e}"
        );
        let e = parse_table("t.csv", "0.5,0\n1,1\n").unwrap_err();
        assert!(e.to_string().contains("not 0"), "{e}");
        let e = parse_table("t.csv", "0,0,1\n1,1\n").unwrap_err();
        assert!(e.to_string().contains("row 2 has 2 values"), "{e}");
    }
}
