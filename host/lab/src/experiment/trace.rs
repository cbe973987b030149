//! [`Trace`]: the per-cycle record of a run (preallocated for the whole run) and its CSV.

use std::io::{self, Write};

/// A per-joint column of the trace.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Column {
    /// Desired position q_d, rad.
    DesiredQ,
    /// True plant position q, rad.
    Q,
    /// Desired velocity q̇_d, rad/s.
    DesiredDq,
    /// True plant velocity q̇, rad/s.
    Dq,
    /// Velocity the controller used (Kalman estimate or measured), rad/s.
    DqUsed,
    /// Torque applied by the plant's actuators (command after saturation), N·m.
    Torque,
    /// Torque the on-the-fly model predicts along the reference (Fig. 6), N·m.
    ModelTorque,
    /// PBAFC estimate β̂_v, N·m·s/rad (NaN for other laws).
    BetaV,
    /// PBAFC estimate β̂_c, N·m (NaN for other laws).
    BetaC,
}

/// Column groups: the kind of [`Column`], its CSV name and the unit suffix of the CSV header
/// (revolute joints; a prismatic joint's values are in m, m/s, N, N·s/m, N).
const GROUPS: [(Column, &str, &str); 9] = [
    (Column::DesiredQ, "q_d", "rad"),
    (Column::Q, "q", "rad"),
    (Column::DesiredDq, "dq_d", "rad_per_s"),
    (Column::Dq, "dq", "rad_per_s"),
    (Column::DqUsed, "dq_used", "rad_per_s"),
    (Column::Torque, "tau", "Nm"),
    (Column::ModelTorque, "tau_model", "Nm"),
    (Column::BetaV, "beta_v_hat", "Nms_per_rad"),
    (Column::BetaC, "beta_c_hat", "Nm"),
];

/// Row-major samples `t, q_d[n], q[n], q̇_d[n], q̇[n], q̇_used[n], τ[n], τ_model[n], β̂_v[n], β̂_c[n]`,
/// one row per control cycle, preallocated for the whole run.
#[derive(Clone, Debug, PartialEq)]
pub struct Trace {
    dof: usize,
    data: Vec<f64>,
}

/// One cycle's values for [`Trace::push`].
pub(crate) struct Row<'a> {
    pub t: f64,
    pub q_d: &'a [f64],
    pub q: &'a [f64],
    pub dq_d: &'a [f64],
    pub dq: &'a [f64],
    pub dq_used: &'a [f64],
    pub tau: &'a [f64],
    pub tau_model: &'a [f64],
    pub beta: Option<&'a [[f64; 2]]>,
}

impl Trace {
    fn stride(dof: usize) -> usize {
        1 + GROUPS.len() * dof
    }

    /// Room for `cycles` rows of `dof` joints.
    pub(crate) fn with_capacity(dof: usize, cycles: usize) -> Trace {
        Trace {
            dof,
            data: Vec::with_capacity(cycles * Self::stride(dof)),
        }
    }

    /// Appends one row (within the preallocated capacity: no allocation).
    pub(crate) fn push(&mut self, r: &Row<'_>) {
        self.data.push(r.t);
        for s in [r.q_d, r.q, r.dq_d, r.dq, r.dq_used, r.tau, r.tau_model] {
            self.data.extend_from_slice(&s[..self.dof]);
        }
        for c in 0..2 {
            for j in 0..self.dof {
                self.data.push(r.beta.map_or(f64::NAN, |b| b[j][c]));
            }
        }
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// Number of rows (cycles).
    pub fn len(&self) -> usize {
        self.data.len() / Self::stride(self.dof)
    }

    /// Whether the trace is empty.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Time of row `k`, s.
    pub fn time(&self, k: usize) -> f64 {
        self.data[k * Self::stride(self.dof)]
    }

    /// Value of `column` for joint `j` in row `k`.
    pub fn value(&self, k: usize, column: Column, j: usize) -> f64 {
        let g = GROUPS
            .iter()
            .position(|(c, _, _)| *c == column)
            .unwrap_or_default();
        self.data[k * Self::stride(self.dof) + 1 + g * self.dof + j]
    }

    /// Writes the trace as CSV with a header naming quantity, joint (1…N, as in the tables and
    /// plots) and unit: `t_s,q_d1_rad,…,q_dN_rad,q1_rad,…,dq1_rad_per_s,…,tau1_Nm,…,
    /// tau_model1_Nm,…,beta_v_hat1_Nms_per_rad,…,beta_c_hat1_Nm,…` (SI units, see [`Column`];
    /// the units are those of a revolute joint); β̂ columns are empty for non-adaptive laws.
    pub fn write_csv(&self, mut w: impl Write) -> io::Result<()> {
        let mut header = String::from("t_s");
        for (_, name, unit) in GROUPS {
            for j in 1..=self.dof {
                header.push_str(&format!(",{name}{j}_{unit}"));
            }
        }
        writeln!(w, "{header}")?;
        let stride = Self::stride(self.dof);
        for row in self.data.chunks_exact(stride) {
            let mut line = String::with_capacity(stride * 12);
            for (i, v) in row.iter().enumerate() {
                if i > 0 {
                    line.push(',');
                }
                if v.is_finite() {
                    line.push_str(&format!("{v:.9e}"));
                }
            }
            writeln!(w, "{line}")?;
        }
        Ok(())
    }
}
