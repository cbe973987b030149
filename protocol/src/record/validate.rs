//! Validation rules shared by firmware and host: is a [`ModuleRecord`] physically meaningful?
//!
//! Rules (field paths use the characterization-file names, e.g. `distal.inertia`, `joint.gear_ratio`):
//! * every real number is finite;
//! * `name` is not empty;
//! * every part: `mass ≥ 0`; a massless part has an all-zero inertia (its `com` is irrelevant);
//!   otherwise the inertia about the centre of mass, from Steiner's theorem
//!   `I_c = I_o − m (|c|² E − c cᵀ)` (`I_o` about the frame origin, `c` the CoM), is positive
//!   semidefinite and its principal moments satisfy the triangle inequality `λ_i ≤ λ_j + λ_k`
//!   (paper, Table II; synthesis.md §1). Both checks allow a tolerance of [`INERTIA_REL_TOL`] times
//!   the tensor's scale `tr(I_o) + 2 m |c|²`, about a hundred f32 rounding steps;
//! * joint: `lower_limit < upper_limit`; `velocity_limit`, `torque_limit`, `current_limit`,
//!   `rated_torque`, `gear_ratio`, `torque_constant` are `> 0`; `rotor_inertia`,
//!   `viscous_friction`, `coulomb_friction` are `≥ 0`.
//!
//! Joint data exists exactly for joint modules by construction of [`ModuleBody`].
//! The checks widen to `f64`; principal moments come from a cyclic Jacobi eigenvalue iteration
//! (no `std`, no allocation).

use core::fmt;

use super::{
    Inertia, JointData, LinkModule, MassProperties, ModuleBody, ModuleName, ModuleRecord, Part,
};

/// Relative tolerance of the inertia consistency checks (see the module docs).
pub const INERTIA_REL_TOL: f64 = 1e-5;

/// What is wrong with a field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reason {
    /// NaN or infinite (the first offending component for vectors and tensors).
    NotFinite { value: f32 },
    /// Must be ≥ 0.
    Negative { value: f32 },
    /// Must be > 0.
    NotPositive { value: f32 },
    /// `lower_limit < upper_limit` violated.
    LimitsNotOrdered { lower: f32, upper: f32 },
    /// A part with zero mass has a non-zero inertia tensor.
    InertiaWithoutMass,
    /// The inertia about the centre of mass has a negative principal moment (kg·m²).
    NotPositiveSemidefinite { principal_moments: [f64; 3] },
    /// A principal moment about the centre of mass exceeds the sum of the other two (kg·m²).
    TriangleInequality { principal_moments: [f64; 3] },
    /// The module name is empty.
    EmptyName,
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Reason::NotFinite { value } => write!(f, "not a finite number ({value})"),
            Reason::Negative { value } => write!(f, "must be >= 0, is {value}"),
            Reason::NotPositive { value } => write!(f, "must be > 0, is {value}"),
            Reason::LimitsNotOrdered { lower, upper } => write!(
                f,
                "lower_limit ({lower}) must be less than upper_limit ({upper})"
            ),
            Reason::InertiaWithoutMass => {
                write!(f, "part has zero mass but a non-zero inertia tensor")
            }
            Reason::NotPositiveSemidefinite {
                principal_moments: [a, b, c],
            } => write!(
                f,
                "not physically consistent: the inertia about the centre of mass has principal \
                 moments {a:.6e}, {b:.6e}, {c:.6e} kg*m^2, one is negative (not positive semidefinite)"
            ),
            Reason::TriangleInequality {
                principal_moments: [a, b, c],
            } => write!(
                f,
                "not physically consistent: principal moments about the centre of mass \
                 {a:.6e}, {b:.6e}, {c:.6e} kg*m^2 violate the triangle inequality"
            ),
            Reason::EmptyName => write!(f, "module name is empty"),
        }
    }
}

/// One problem of one record: which module, which field, why.
#[derive(Clone, Debug, PartialEq)]
pub struct ValidationError {
    /// Serial number of the module (identity).
    pub serial: u32,
    /// Name of the module.
    pub name: ModuleName,
    /// Field path with the characterization-file names, e.g. `"distal.inertia"`.
    pub field: &'static str,
    /// What is wrong.
    pub reason: Reason,
}

impl fmt::Display for ValidationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "module {} (serial {}): {}: {}",
            self.name, self.serial, self.field, self.reason
        )
    }
}

impl core::error::Error for ValidationError {}

/// Check `rec`; the first problem found is returned.
pub fn validate(rec: &ModuleRecord) -> Result<(), ValidationError> {
    let mut first = None;
    validate_each(rec, |e| {
        if first.is_none() {
            first = Some(e);
        }
    });
    match first {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Check `rec` and call `f` once for every problem, in field order.
pub fn validate_each(rec: &ModuleRecord, mut f: impl FnMut(ValidationError)) {
    let mut report = |field: &'static str, reason: Reason| {
        f(ValidationError {
            serial: rec.identity.serial,
            name: rec.name.clone(),
            field,
            reason,
        })
    };
    if rec.name.is_empty() {
        report("name", Reason::EmptyName);
    }
    match &rec.body {
        ModuleBody::Joint(j) => {
            check_part(&j.proximal, &PROXIMAL, &mut report);
            check_joint(&j.joint, &mut report);
            check_part(&j.distal, &DISTAL, &mut report);
        }
        ModuleBody::Link(l) | ModuleBody::EndEffector(l) => check_link(l, &mut report),
    }
}

/// Field paths of one part.
struct PartFields {
    a: &'static str,
    alpha: &'static str,
    p: &'static str,
    n: &'static str,
    delta: &'static str,
    mass: &'static str,
    com: &'static str,
    inertia: &'static str,
}

macro_rules! part_fields {
    ($p:literal) => {
        PartFields {
            a: concat!($p, ".a"),
            alpha: concat!($p, ".alpha"),
            p: concat!($p, ".p"),
            n: concat!($p, ".n"),
            delta: concat!($p, ".delta"),
            mass: concat!($p, ".mass"),
            com: concat!($p, ".com"),
            inertia: concat!($p, ".inertia"),
        }
    };
}

const PROXIMAL: PartFields = part_fields!("proximal");
const DISTAL: PartFields = part_fields!("distal");
const LINK: PartFields = part_fields!("link");

type Report<'a> = dyn FnMut(&'static str, Reason) + 'a;

fn finite(field: &'static str, v: f32, report: &mut Report<'_>) -> bool {
    if v.is_finite() {
        true
    } else {
        report(field, Reason::NotFinite { value: v });
        false
    }
}

fn positive(field: &'static str, v: f32, report: &mut Report<'_>) {
    if finite(field, v, report) && v <= 0.0 {
        report(field, Reason::NotPositive { value: v });
    }
}

fn non_negative(field: &'static str, v: f32, report: &mut Report<'_>) {
    if finite(field, v, report) && v < 0.0 {
        report(field, Reason::Negative { value: v });
    }
}

fn all_finite(field: &'static str, vs: &[f32], report: &mut Report<'_>) -> bool {
    match vs.iter().find(|v| !v.is_finite()) {
        Some(&value) => {
            report(field, Reason::NotFinite { value });
            false
        }
        None => true,
    }
}

fn check_part(part: &Part, fields: &PartFields, report: &mut Report<'_>) {
    let k = &part.kinematics;
    finite(fields.a, k.a, report);
    finite(fields.alpha, k.alpha, report);
    finite(fields.p, k.p, report);
    finite(fields.n, k.n, report);
    finite(fields.delta, k.delta, report);
    check_mass(&part.mass, fields, report);
}

fn check_link(l: &LinkModule, report: &mut Report<'_>) {
    finite(LINK.a, l.a, report);
    finite(LINK.alpha, l.alpha, report);
    finite(LINK.p, l.p, report);
    finite(LINK.n, l.n, report);
    finite("link.delta_in", l.delta_in, report);
    finite("link.delta_out", l.delta_out, report);
    check_mass(&l.mass, &LINK, report);
}

fn check_joint(j: &JointData, report: &mut Report<'_>) {
    finite("joint.delta", j.delta, report);
    let lo = finite("joint.lower_limit", j.lower_limit, report);
    let hi = finite("joint.upper_limit", j.upper_limit, report);
    if lo && hi && j.lower_limit >= j.upper_limit {
        report(
            "joint.upper_limit",
            Reason::LimitsNotOrdered {
                lower: j.lower_limit,
                upper: j.upper_limit,
            },
        );
    }
    positive("joint.velocity_limit", j.velocity_limit, report);
    positive("joint.torque_limit", j.torque_limit, report);
    positive("joint.current_limit", j.current_limit, report);
    non_negative("joint.rotor_inertia", j.rotor_inertia, report);
    positive("joint.gear_ratio", j.gear_ratio, report);
    non_negative("joint.viscous_friction", j.viscous_friction, report);
    non_negative("joint.coulomb_friction", j.coulomb_friction, report);
    positive("joint.torque_constant", j.torque_constant, report);
    positive("joint.rated_torque", j.rated_torque, report);
}

fn inertia_components(i: &Inertia) -> [f32; 6] {
    [i.xx, i.yy, i.zz, i.xy, i.xz, i.yz]
}

fn check_mass(m: &MassProperties, fields: &PartFields, report: &mut Report<'_>) {
    let mass_ok = finite(fields.mass, m.mass, report);
    if mass_ok && m.mass < 0.0 {
        report(fields.mass, Reason::Negative { value: m.mass });
    }
    let com_ok = all_finite(fields.com, &m.com, report);
    let inertia = inertia_components(&m.inertia);
    let inertia_ok = all_finite(fields.inertia, &inertia, report);
    if !(mass_ok && com_ok && inertia_ok) || m.mass < 0.0 {
        return;
    }
    if m.mass == 0.0 {
        if inertia.iter().any(|&v| v != 0.0) {
            report(fields.inertia, Reason::InertiaWithoutMass);
        }
        return;
    }
    if let Some(reason) = inertia_inconsistency(m) {
        report(fields.inertia, reason);
    }
}

/// The inertia about the CoM (Steiner), checked for semidefiniteness and the triangle inequality.
fn inertia_inconsistency(m: &MassProperties) -> Option<Reason> {
    let mass = f64::from(m.mass);
    let c = m.com.map(f64::from);
    let io = m.inertia.to_matrix().map(|row| row.map(f64::from));
    let c2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
    let mut ic = [[0.0f64; 3]; 3];
    for r in 0..3 {
        for k in 0..3 {
            let e = if r == k { c2 } else { 0.0 };
            ic[r][k] = io[r][k] - mass * (e - c[r] * c[k]);
        }
    }
    let scale = (io[0][0] + io[1][1] + io[2][2]).abs() + 2.0 * mass * c2;
    let tol = INERTIA_REL_TOL * scale;
    let mut l = symmetric_eigenvalues(ic);
    sort3(&mut l);
    if l[0] < -tol {
        return Some(Reason::NotPositiveSemidefinite {
            principal_moments: l,
        });
    }
    if l[2] > l[0] + l[1] + tol {
        return Some(Reason::TriangleInequality {
            principal_moments: l,
        });
    }
    None
}

fn sort3(l: &mut [f64; 3]) {
    for i in 0..3 {
        for k in i + 1..3 {
            if l[k] < l[i] {
                l.swap(i, k);
            }
        }
    }
}

/// Square root by Newton's method (no `std` float math in `core`). `x ≥ 0`.
fn sqrt(x: f64) -> f64 {
    if x <= 0.0 || !x.is_finite() {
        return if x.is_finite() { 0.0 } else { x };
    }
    // Exponent halved: within a factor of 2 of the root; Newton then doubles the digits each step.
    let mut y = f64::from_bits((x.to_bits() >> 1) + (1023u64 << 51));
    for _ in 0..8 {
        y = 0.5 * (y + x / y);
    }
    y
}

/// Eigenvalues of a symmetric 3×3 matrix by cyclic Jacobi rotations.
fn symmetric_eigenvalues(mut a: [[f64; 3]; 3]) -> [f64; 3] {
    for _sweep in 0..32 {
        let off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
        let diag = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
        if off <= 1e-30 * diag || off == 0.0 {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            if a[p][q] == 0.0 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + sqrt(theta * theta + 1.0));
            let cos = 1.0 / sqrt(t * t + 1.0);
            let sin = t * cos;
            // a ← Jᵀ a J with the rotation J in the (p, q) plane.
            for row in a.iter_mut() {
                let (akp, akq) = (row[p], row[q]);
                row[p] = cos * akp - sin * akq;
                row[q] = sin * akp + cos * akq;
            }
            let (rp, rq) = (a[p], a[q]);
            a[p] = core::array::from_fn(|k| cos * rp[k] - sin * rq[k]);
            a[q] = core::array::from_fn(|k| sin * rp[k] + cos * rq[k]);
        }
    }
    [a[0][0], a[1][1], a[2][2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqrt_matches_std() {
        for x in [1e-12, 0.25, 2.0, 3.0, 1e6, 123.456] {
            assert!((sqrt(x) - x.sqrt()).abs() <= 1e-15 * x.sqrt(), "{x}");
        }
    }

    #[test]
    fn eigenvalues_of_a_known_matrix() {
        // [[2,1,0],[1,2,0],[0,0,5]] has eigenvalues 1, 3, 5.
        let mut l = symmetric_eigenvalues([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 5.0]]);
        sort3(&mut l);
        for (got, want) in l.iter().zip([1.0, 3.0, 5.0]) {
            assert!((got - want).abs() < 1e-12, "{l:?}");
        }
        // Full matrix: trace and determinant are preserved (4 + 5 + 6 = 15; det = 4*(30-4) - 1*(6-4) + 2*(2-10) = 104 - 2 - 16 = 86).
        let l = symmetric_eigenvalues([[4.0, 1.0, 2.0], [1.0, 5.0, 2.0], [2.0, 2.0, 6.0]]);
        assert!((l[0] + l[1] + l[2] - 15.0).abs() < 1e-10);
        assert!((l[0] * l[1] * l[2] - 86.0).abs() < 1e-9);
    }
}
