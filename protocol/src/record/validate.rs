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
//!   `viscous_friction`, `coulomb_friction` are `≥ 0`;
//! * every number lies within the plausible physical range of [`Plausibility`] ([`Plausibility::HARD`]
//!   by default: |length| ≤ 10 m, mass ≤ 1000 kg, …). A finite but absurd value such as `a = 3e38`
//!   would otherwise synthesize a model whose inertias are not finite or not physical;
//! * `name` is printable text: no control character (C0, DEL, C1: ESC, newline, …) and no
//!   bidirectional-override character, so a name can never drive a terminal ([`Reason::NameNotPrintable`]
//!   gives the byte offset). [`printable`] escapes any other string for display.
//!
//! Joint data exists exactly for joint modules by construction of [`ModuleBody`].
//! The checks widen to `f64`; principal moments come from a cyclic Jacobi eigenvalue iteration
//! (no `std`, no allocation).

use core::fmt;

use super::{
    Inertia, JointData, JointType, LinkModule, MassProperties, ModuleBody, ModuleName,
    ModuleRecord, Part,
};

/// Relative tolerance of the inertia consistency checks (see the module docs).
pub const INERTIA_REL_TOL: f64 = 1e-5;

/// Plausible physical ranges of the numbers of a record (magnitudes; SI units as in the record).
///
/// [`Plausibility::HARD`] is what every module's firmware enforces before it stores a record and
/// what [`validate`] checks: the hard physical bound of this system. A host may check a record and
/// its synthesized model against tighter bounds (a characterization file's `[plausibility]` table),
/// never against wider ones — a record beyond the hard bounds could not be stored in a module anyway.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plausibility {
    /// Largest |a|, |p|, |n| of a part or link and largest |component| of a centre of mass, m;
    /// also the largest travel of a prismatic joint's limits.
    pub max_length_m: f64,
    /// Largest mass of one rigid part, kg.
    pub max_mass_kg: f64,
}

impl Plausibility {
    /// The hard bounds: |length| ≤ 10 m, mass ≤ 1000 kg (the ranges of the constants below are fixed).
    pub const HARD: Plausibility = Plausibility {
        max_length_m: 10.0,
        max_mass_kg: 1000.0,
    };

    /// Largest |component| of an inertia tensor about its frame origin, kg·m²: `4 m_max L_max²` —
    /// a part of mass ≤ m_max whose points lie within L_max of its CoM has principal moments about
    /// the CoM ≤ m_max L_max², and Steiner adds at most `m |c|²` ≤ 3 m_max L_max².
    pub fn max_inertia_kg_m2(&self) -> f64 {
        4.0 * self.max_mass_kg * self.max_length_m * self.max_length_m
    }
}

impl Plausibility {
    /// The bounds [`validate_within`] applies for `self`: each clamped to [`Plausibility::HARD`]
    /// (a bound that is not positive, or wider than the hard one, is the hard one).
    pub fn effective(&self) -> Plausibility {
        Plausibility {
            max_length_m: clamp_bound(self.max_length_m, Plausibility::HARD.max_length_m),
            max_mass_kg: clamp_bound(self.max_mass_kg, Plausibility::HARD.max_mass_kg),
        }
    }

    /// Does a record within `self` lie within `other` as well (every effective bound of `self`
    /// at most that of `other`)?
    pub fn implies(&self, other: &Plausibility) -> bool {
        let (a, b) = (self.effective(), other.effective());
        a.max_length_m <= b.max_length_m && a.max_mass_kg <= b.max_mass_kg
    }
}

impl Default for Plausibility {
    fn default() -> Self {
        Plausibility::HARD
    }
}

/// Largest |angle| (α, δ, δ^J, δ_in, δ_out), rad: two full turns either way.
pub const MAX_ANGLE_RAD: f64 = 4.0 * core::f64::consts::PI;
/// Largest |position limit| of a revolute joint, rad (16 turns; prismatic joints use the length bound).
pub const MAX_REVOLUTE_TRAVEL_RAD: f64 = 100.0;
/// Largest joint velocity limit, rad/s (m/s).
pub const MAX_VELOCITY_RAD_S: f64 = 1000.0;
/// Largest torque (torque_limit, rated_torque, coulomb_friction), N·m (N for prismatic joints).
pub const MAX_TORQUE_NM: f64 = 1.0e5;
/// Largest viscous friction β_v, N·m·s/rad.
pub const MAX_VISCOUS_FRICTION: f64 = 1.0e5;
/// Largest motor current limit, A.
pub const MAX_CURRENT_A: f64 = 1000.0;
/// Largest motor-side rotor inertia I_m, kg·m² (kg for prismatic joints).
pub const MAX_ROTOR_INERTIA_KG_M2: f64 = 10.0;
/// Largest gear ratio k_r.
pub const MAX_GEAR_RATIO: f64 = 1.0e4;
/// Largest motor torque constant k_τ, N·m/A.
pub const MAX_TORQUE_CONSTANT: f64 = 100.0;

/// Is `c` allowed in a module name? Not a control character (C0, DEL, C1) and not a bidirectional
/// embedding/override/isolate mark (U+202A–U+202E, U+2066–U+2069) or U+200E/U+200F.
pub fn is_printable_char(c: char) -> bool {
    !(c.is_control()
        || matches!(c, '\u{200e}' | '\u{200f}' | '\u{202a}'..='\u{202e}' | '\u{2066}'..='\u{2069}'))
}

/// Displays `s` with every character that is not [`is_printable_char`] escaped (`\u{1b}`), and
/// backslashes doubled, so text from a file or from a bus cannot drive a terminal.
pub fn printable(s: &str) -> Printable<'_> {
    Printable(s)
}

/// See [`printable`].
#[derive(Clone, Copy, Debug)]
pub struct Printable<'a>(pub &'a str);

impl fmt::Display for Printable<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use core::fmt::Write;
        for c in self.0.chars() {
            if c == '\\' {
                f.write_str("\\\\")?;
            } else if is_printable_char(c) {
                f.write_char(c)?;
            } else {
                write!(f, "{}", c.escape_unicode())?;
            }
        }
        Ok(())
    }
}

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
    /// The module name contains `ch`, a control or bidirectional-override character, at byte `offset`.
    NameNotPrintable { offset: usize, ch: char },
    /// Finite but outside the plausible range: `|value| ≤ max` (`unit`), see [`Plausibility`].
    Implausible {
        value: f32,
        max: f64,
        unit: &'static str,
    },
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
            Reason::NameNotPrintable { offset, ch } => write!(
                f,
                "name contains the non-printable character {} at byte offset {offset}",
                ch.escape_unicode()
            ),
            Reason::Implausible { value, max, unit } => write!(
                f,
                "implausible: {value:e} {unit} is outside the plausible range |value| <= {max} {unit}"
            ),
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
            printable(&self.name),
            self.serial,
            self.field,
            self.reason
        )
    }
}

impl core::error::Error for ValidationError {}

/// A module record that passed [`validate_within`]: the only way to build one is
/// [`ValidatedRecord::new`] or [`ValidatedRecord::within`], so a function taking a
/// `ValidatedRecord` (the host's model synthesis) needs no checks of its own. Derefs to the
/// [`ModuleRecord`].
#[derive(Clone, Debug, PartialEq)]
pub struct ValidatedRecord {
    record: ModuleRecord,
    bounds: Plausibility,
}

impl ValidatedRecord {
    /// Validate `record` against the rules and [`Plausibility::HARD`].
    pub fn new(record: ModuleRecord) -> Result<ValidatedRecord, ValidationError> {
        ValidatedRecord::within(record, &Plausibility::HARD)
    }

    /// Validate `record` against the rules and the plausible ranges `bounds` (clamped to
    /// [`Plausibility::HARD`], [`validate_within`]).
    pub fn within(
        record: ModuleRecord,
        bounds: &Plausibility,
    ) -> Result<ValidatedRecord, ValidationError> {
        validate_within(&record, bounds)?;
        Ok(ValidatedRecord {
            record,
            bounds: bounds.effective(),
        })
    }

    /// The record.
    pub fn record(&self) -> &ModuleRecord {
        &self.record
    }

    /// The record, giving up the proof of validity.
    pub fn into_record(self) -> ModuleRecord {
        self.record
    }

    /// The (effective) plausible ranges the record was validated within.
    pub fn bounds(&self) -> Plausibility {
        self.bounds
    }

    /// Check the record against `bounds` too: nothing to do when it was validated within bounds
    /// at least as tight, else [`validate_within`] (the same rules, the tighter ranges).
    pub fn check_within(&self, bounds: &Plausibility) -> Result<(), ValidationError> {
        if self.bounds.implies(bounds) {
            Ok(())
        } else {
            validate_within(&self.record, bounds)
        }
    }
}

impl core::ops::Deref for ValidatedRecord {
    type Target = ModuleRecord;
    fn deref(&self) -> &ModuleRecord {
        &self.record
    }
}

impl AsRef<ModuleRecord> for ValidatedRecord {
    fn as_ref(&self) -> &ModuleRecord {
        &self.record
    }
}

/// Check `rec` against the rules and [`Plausibility::HARD`]; the first problem found is returned.
pub fn validate(rec: &ModuleRecord) -> Result<(), ValidationError> {
    validate_within(rec, &Plausibility::HARD)
}

/// [`validate`] with the plausible ranges `bounds` (each clamped to [`Plausibility::HARD`]).
pub fn validate_within(rec: &ModuleRecord, bounds: &Plausibility) -> Result<(), ValidationError> {
    let mut first = None;
    validate_each_within(rec, bounds, |e| {
        if first.is_none() {
            first = Some(e);
        }
    });
    match first {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Check `rec` against the rules and [`Plausibility::HARD`]; call `f` once for every problem, in
/// field order.
pub fn validate_each(rec: &ModuleRecord, f: impl FnMut(ValidationError)) {
    validate_each_within(rec, &Plausibility::HARD, f)
}

/// [`validate_each`] with the plausible ranges `bounds` (each clamped to [`Plausibility::HARD`]:
/// a wider bound than the hard one has no effect).
pub fn validate_each_within(
    rec: &ModuleRecord,
    bounds: &Plausibility,
    mut f: impl FnMut(ValidationError),
) {
    let b = bounds.effective();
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
    if let Some((offset, ch)) = rec
        .name
        .char_indices()
        .find(|&(_, c)| !is_printable_char(c))
    {
        report("name", Reason::NameNotPrintable { offset, ch });
    }
    match &rec.body {
        ModuleBody::Joint(j) => {
            check_part(&j.proximal, &PROXIMAL, &b, &mut report);
            check_joint(&j.joint, &b, &mut report);
            check_part(&j.distal, &DISTAL, &b, &mut report);
        }
        ModuleBody::Link(l) | ModuleBody::EndEffector(l) => check_link(l, &b, &mut report),
    }
}

/// `bound` if it is a positive number no larger than `hard`, else `hard`.
fn clamp_bound(bound: f64, hard: f64) -> f64 {
    if bound > 0.0 && bound <= hard {
        bound
    } else {
        hard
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

/// `|v| ≤ max`, for a finite `v` (non-finite values are reported by [`finite`]).
fn within(field: &'static str, v: f32, max: f64, unit: &'static str, report: &mut Report<'_>) {
    if v.is_finite() && f64::from(v).abs() > max {
        report(
            field,
            Reason::Implausible {
                value: v,
                max,
                unit,
            },
        );
    }
}

/// [`within`] for the first out-of-range component of `vs`.
fn all_within(
    field: &'static str,
    vs: &[f32],
    max: f64,
    unit: &'static str,
    report: &mut Report<'_>,
) {
    if let Some(&v) = vs
        .iter()
        .find(|v| v.is_finite() && f64::from(**v).abs() > max)
    {
        within(field, v, max, unit, report);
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

fn length(field: &'static str, v: f32, b: &Plausibility, report: &mut Report<'_>) {
    if finite(field, v, report) {
        within(field, v, b.max_length_m, "m", report);
    }
}

fn angle(field: &'static str, v: f32, report: &mut Report<'_>) {
    if finite(field, v, report) {
        within(field, v, MAX_ANGLE_RAD, "rad", report);
    }
}

fn check_part(part: &Part, fields: &PartFields, b: &Plausibility, report: &mut Report<'_>) {
    let k = &part.kinematics;
    length(fields.a, k.a, b, report);
    angle(fields.alpha, k.alpha, report);
    length(fields.p, k.p, b, report);
    length(fields.n, k.n, b, report);
    angle(fields.delta, k.delta, report);
    check_mass(&part.mass, fields, b, report);
}

fn check_link(l: &LinkModule, b: &Plausibility, report: &mut Report<'_>) {
    length(LINK.a, l.a, b, report);
    angle(LINK.alpha, l.alpha, report);
    length(LINK.p, l.p, b, report);
    length(LINK.n, l.n, b, report);
    angle("link.delta_in", l.delta_in, report);
    angle("link.delta_out", l.delta_out, report);
    check_mass(&l.mass, &LINK, b, report);
}

fn check_joint(j: &JointData, b: &Plausibility, report: &mut Report<'_>) {
    angle("joint.delta", j.delta, report);
    let lo = finite("joint.lower_limit", j.lower_limit, report);
    let hi = finite("joint.upper_limit", j.upper_limit, report);
    let (travel, travel_unit) = match j.joint_type {
        JointType::Revolute => (MAX_REVOLUTE_TRAVEL_RAD, "rad"),
        JointType::Prismatic => (b.max_length_m, "m"),
    };
    within(
        "joint.lower_limit",
        j.lower_limit,
        travel,
        travel_unit,
        report,
    );
    within(
        "joint.upper_limit",
        j.upper_limit,
        travel,
        travel_unit,
        report,
    );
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
    for (field, v, max, unit) in [
        (
            "joint.velocity_limit",
            j.velocity_limit,
            MAX_VELOCITY_RAD_S,
            "rad/s",
        ),
        ("joint.torque_limit", j.torque_limit, MAX_TORQUE_NM, "N*m"),
        ("joint.current_limit", j.current_limit, MAX_CURRENT_A, "A"),
        (
            "joint.rotor_inertia",
            j.rotor_inertia,
            MAX_ROTOR_INERTIA_KG_M2,
            "kg*m^2",
        ),
        ("joint.gear_ratio", j.gear_ratio, MAX_GEAR_RATIO, ""),
        (
            "joint.viscous_friction",
            j.viscous_friction,
            MAX_VISCOUS_FRICTION,
            "N*m*s/rad",
        ),
        (
            "joint.coulomb_friction",
            j.coulomb_friction,
            MAX_TORQUE_NM,
            "N*m",
        ),
        (
            "joint.torque_constant",
            j.torque_constant,
            MAX_TORQUE_CONSTANT,
            "N*m/A",
        ),
        ("joint.rated_torque", j.rated_torque, MAX_TORQUE_NM, "N*m"),
    ] {
        within(field, v, max, unit, report);
    }
}

fn inertia_components(i: &Inertia) -> [f32; 6] {
    [i.xx, i.yy, i.zz, i.xy, i.xz, i.yz]
}

fn check_mass(m: &MassProperties, fields: &PartFields, b: &Plausibility, report: &mut Report<'_>) {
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
    within(fields.mass, m.mass, b.max_mass_kg, "kg", report);
    all_within(fields.com, &m.com, b.max_length_m, "m", report);
    let max_inertia = b.max_inertia_kg_m2();
    all_within(fields.inertia, &inertia, max_inertia, "kg*m^2", report);
    if f64::from(m.mass) > b.max_mass_kg
        || m.com.iter().any(|&c| f64::from(c).abs() > b.max_length_m)
        || inertia.iter().any(|&v| f64::from(v).abs() > max_inertia)
    {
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
