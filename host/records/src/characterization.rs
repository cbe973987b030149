//! Characterization files (TOML) → module records. Schema: `data/modules/schunk-lwa4p.toml`.
//!
//! A file has `[[module]]` tables (`name`, `kind` = `"joint" | "link" | "end_effector"`, `serial`, and
//! `[module.proximal]`, `[module.joint]`, `[module.distal]` for joints or `[module.link]` for links and
//! end-effectors) and `[[assembly]]` tables (`name`, `modules` = names in chain order, base first).
//! Units and frames are those of [`protocol::record`] (synthesis.md §1). Each inertia is a full 3×3
//! matrix in the file; it must be symmetric (relative tolerance [`SYMMETRY_REL_TOL`]).
//!
//! Optional fields and their defaults:
//! * module `vendor_id` = [`DEFAULT_VENDOR_ID`] (a placeholder, not a CiA-assigned id);
//! * module `product_code` = [`default_product_code`] of the kind (joint 1, link 2, end-effector 3);
//! * module `revision` = 1;
//! * joint `velocity_limit` = [`DEFAULT_VELOCITY_LIMIT`] rad/s (a conservative placeholder, not from a
//!   data sheet; m/s for prismatic joints);
//! * joint `torque_limit` = k_τ · k_r · `current_limit` (the actuator map τ(c) at the current limit);
//! * joint `rated_torque` = `torque_limit`.
//!
//! Optional top-level `[plausibility]` table (`max_length_m`, `max_mass_kg`): the plausible ranges
//! every record of the file and every model synthesized from it must satisfy. Defaults and upper
//! bounds are the hard bounds of [`Plausibility::HARD`] (10 m, 1000 kg), which every module's
//! firmware enforces: a file may tighten them, not widen them.
//!
//! Module and assembly names must be printable text: no control character (ESC, newline, …) and no
//! bidirectional override; the error gives the byte offset. A file is read up to
//! [`crate::input::MAX_CHARACTERIZATION_BYTES`] (4 MiB) and must be UTF-8.
//!
//! Every error names the file, the module (name and serial where known), the field path and, for
//! errors of the TOML layer, the line and column. Nothing is half-loaded: [`CharacterizationFile::parse`]
//! either returns a file whose every record and assembly is valid, or every problem found.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use protocol::record::{
    self, Identity, Inertia, JointData, JointModule, JointType, LinkModule, MassProperties,
    ModuleBody, ModuleName, ModuleRecord, Part, PartKinematics, Plausibility, printable,
};
use serde::Deserialize;
use serde_json::json;

/// Vendor id written when a module gives none: a placeholder, not a CiA-assigned id.
pub const DEFAULT_VENDOR_ID: u32 = 0x0000_0A1D;
/// Velocity limit written when a joint gives none, rad/s (m/s for prismatic joints).
pub const DEFAULT_VELOCITY_LIMIT: f64 = std::f64::consts::FRAC_PI_2;
/// Revision written when a module gives none.
pub const DEFAULT_REVISION: u32 = 1;
/// Relative tolerance of the inertia symmetry check: |I_rc − I_cr| ≤ tol · max|I|.
pub const SYMMETRY_REL_TOL: f64 = 1e-9;

/// Product code written when a module gives none: one per kind.
pub fn default_product_code(kind: record::ModuleKind) -> u32 {
    match kind {
        record::ModuleKind::Joint => 1,
        record::ModuleKind::Link => 2,
        record::ModuleKind::EndEffector => 3,
    }
}

// ---------------------------------------------------------------------------------------------
// File schema (serde)

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileToml {
    module: Vec<toml::Table>,
    #[serde(default)]
    assembly: Vec<AssemblyToml>,
    plausibility: Option<PlausibilityToml>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlausibilityToml {
    max_length_m: Option<f64>,
    max_mass_kg: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileTomlTyped {
    #[allow(dead_code)]
    module: Vec<ModuleToml>,
    #[serde(default)]
    #[allow(dead_code)]
    assembly: Vec<AssemblyToml>,
    #[allow(dead_code)]
    plausibility: Option<PlausibilityToml>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AssemblyToml {
    name: String,
    modules: Vec<String>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum KindToml {
    Joint,
    Link,
    EndEffector,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModuleToml {
    name: String,
    kind: KindToml,
    serial: u32,
    vendor_id: Option<u32>,
    product_code: Option<u32>,
    revision: Option<u32>,
    proximal: Option<PartToml>,
    distal: Option<PartToml>,
    joint: Option<JointToml>,
    link: Option<LinkToml>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PartToml {
    a: f64,
    alpha: f64,
    p: f64,
    n: f64,
    delta: f64,
    mass: f64,
    com: [f64; 3],
    inertia: [[f64; 3]; 3],
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum JointTypeToml {
    Revolute,
    Prismatic,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct JointToml {
    #[serde(rename = "type")]
    joint_type: JointTypeToml,
    delta: f64,
    lower_limit: f64,
    upper_limit: f64,
    velocity_limit: Option<f64>,
    torque_limit: Option<f64>,
    rated_torque: Option<f64>,
    rotor_inertia: f64,
    gear_ratio: f64,
    viscous_friction: f64,
    coulomb_friction: f64,
    torque_constant: f64,
    current_limit: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LinkToml {
    a: f64,
    alpha: f64,
    p: f64,
    n: f64,
    delta_in: f64,
    delta_out: f64,
    mass: f64,
    com: [f64; 3],
    inertia: [[f64; 3]; 3],
}

// ---------------------------------------------------------------------------------------------
// Errors

/// One problem in a characterization file.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// `"PB1.1 (serial 1001)"`, or `None` for problems outside a module (assemblies, top level).
    pub module: Option<String>,
    /// Field path, e.g. `"distal.inertia"`, `"assembly I"`; may be empty.
    pub field: String,
    /// Why, including line and column where the TOML layer gives them.
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(m) = &self.module {
            write!(f, "module {m}: ")?;
        }
        if !self.field.is_empty() {
            write!(f, "{}: ", self.field)?;
        }
        f.write_str(&self.message)
    }
}

/// Why a characterization file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum CharacterizationError {
    /// The file could not be read. (The I/O error is part of the message, not a `source`, so
    /// that a printed error chain names it once.)
    #[error("{path}: cannot read: {cause}")]
    Io { path: String, cause: std::io::Error },
    /// The file is longer than [`crate::input::MAX_CHARACTERIZATION_BYTES`].
    #[error("{path}: longer than {limit} bytes, the limit for characterization files; refused")]
    TooLong { path: String, limit: u64 },
    /// The file is not UTF-8 text; `offset` is the first invalid byte.
    #[error("{path}: not UTF-8 text: invalid byte at offset {offset}")]
    NotUtf8 { path: String, offset: usize },
    /// Not TOML, or not the characterization schema; one problem (TOML stops at the first).
    #[error("{origin}: {problem}")]
    Schema { origin: String, problem: Problem },
    /// Well-formed TOML with invalid content: every problem found.
    #[error("{origin}: {} problem(s):\n{}", problems.len(), list(problems))]
    Invalid {
        origin: String,
        problems: Vec<Problem>,
    },
    /// An assembly asked for by name does not exist.
    #[error("{origin}: no assembly named {name:?} (the file has: {available})")]
    UnknownAssembly {
        origin: String,
        name: String,
        available: String,
    },
    /// A record failed its encode → decode round trip (a bug, not bad input).
    #[error("{origin}: module {module}: record round trip failed: {cause}")]
    RoundTrip {
        origin: String,
        module: String,
        cause: RoundTripError,
    },
    /// An assembly names a module the file does not define (checked at parse time, so a bug).
    #[error(
        "{origin}: assembly {assembly:?} names module {module}, which the file does not define"
    )]
    MissingModule {
        origin: String,
        assembly: String,
        module: String,
    },
}

fn list(problems: &[Problem]) -> String {
    problems
        .iter()
        .map(|p| format!("  {p}"))
        .collect::<Vec<_>>()
        .join("\n")
}

impl CharacterizationError {
    /// Every problem, one per line item (for `modrob record check`).
    pub fn problems(&self) -> Vec<String> {
        match self {
            CharacterizationError::Invalid { problems, .. } => {
                problems.iter().map(|p| p.to_string()).collect()
            }
            CharacterizationError::Schema { problem, .. } => vec![problem.to_string()],
            other => vec![other.to_string()],
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The loaded file

/// One module of a characterization file.
#[derive(Debug, Clone, PartialEq)]
pub struct ModuleEntry {
    pub name: String,
    pub record: ModuleRecord,
}

/// One assembly: a name and module names in chain order, base first.
#[derive(Debug, Clone, PartialEq)]
pub struct AssemblyEntry {
    pub name: String,
    pub modules: Vec<String>,
}

/// Whether the inertia of `field` (`proximal.inertia`, `distal.inertia`, `link.inertia`), refused
/// as not physical about the centre of mass, would be physical if it *were* about the centre of
/// mass: the record with that part's centre of mass moved to its frame origin (where both are the
/// same) passes that field's check. The usual mistake behind it: a CAD tool's inertia about the
/// centre of mass written where the record wants it about the frame origin.
fn looks_about_com(rec: &ModuleRecord, bounds: &Plausibility, field: &str) -> bool {
    let mut moved = rec.clone();
    let mass = match (&mut moved.body, field) {
        (ModuleBody::Joint(j), "proximal.inertia") => &mut j.proximal.mass,
        (ModuleBody::Joint(j), "distal.inertia") => &mut j.distal.mass,
        (ModuleBody::Link(l) | ModuleBody::EndEffector(l), "link.inertia") => &mut l.mass,
        _ => return false,
    };
    if mass.com == [0.0; 3] {
        return false;
    }
    mass.com = [0.0; 3];
    let mut still_refused = false;
    record::validate_each_within(&moved, bounds, |v| still_refused |= v.field == field);
    !still_refused
}

/// A validated characterization file: every record passed [`protocol::record::validate`].
#[derive(Debug, Clone)]
pub struct CharacterizationFile {
    origin: String,
    modules: Vec<ModuleEntry>,
    assemblies: Vec<AssemblyEntry>,
    plausibility: Plausibility,
}

impl CharacterizationFile {
    /// Read and parse the file at `path`;
    /// [`crate::BUNDLED_LWA4P_NAME`] stands for the bundled LWA-4P file compiled into the binary.
    pub fn load(path: &Path) -> Result<Self, CharacterizationError> {
        let origin = path.display().to_string();
        if crate::is_bundled(path) {
            return Self::parse(crate::BUNDLED_LWA4P_TOML, &origin);
        }
        let bytes = crate::input::read_limited(
            path,
            crate::input::MAX_CHARACTERIZATION_BYTES,
            "characterization files",
        )
        .map_err(|e| match e {
            crate::input::ReadError::Io { path, cause } => {
                CharacterizationError::Io { path, cause }
            }
            crate::input::ReadError::TooLong { path, limit, .. } => {
                CharacterizationError::TooLong { path, limit }
            }
            crate::input::ReadError::NotUtf8 { path, offset } => {
                CharacterizationError::NotUtf8 { path, offset }
            }
        })?;
        let text = String::from_utf8(bytes).map_err(|e| CharacterizationError::NotUtf8 {
            path: origin.clone(),
            offset: e.utf8_error().valid_up_to(),
        })?;
        Self::parse(&text, &origin)
    }

    /// Parse `text`; `origin` (usually the path) prefixes every error.
    pub fn parse(text: &str, origin: &str) -> Result<Self, CharacterizationError> {
        let schema = |problem| CharacterizationError::Schema {
            origin: origin.to_string(),
            problem,
        };
        let file: FileToml =
            toml::from_str(text).map_err(|e| schema(toml_problem(text, None, &e)))?;
        if let Err(e) = toml::from_str::<FileTomlTyped>(text) {
            // Find the module at fault with a per-module pass (exact), the line from `e`'s span.
            let module = file.module.iter().find_map(|m| {
                ModuleToml::deserialize(toml::Value::Table(m.clone()))
                    .err()
                    .map(|_| module_label_from_table(m))
            });
            return Err(schema(toml_problem(text, module, &e)));
        }
        let mut problems = Vec::new();
        let plausibility = plausibility(file.plausibility.as_ref(), &mut problems);
        let mut modules: Vec<ModuleEntry> = Vec::new();
        for table in &file.module {
            let m = match ModuleToml::deserialize(toml::Value::Table(table.clone())) {
                Ok(m) => m,
                Err(e) => {
                    // Unreachable after the typed pass above; reported rather than unwrapped.
                    problems.push(Problem {
                        module: Some(module_label_from_table(table)),
                        field: String::new(),
                        message: e.to_string(),
                    });
                    continue;
                }
            };
            if let Some(record) = to_record(&m, &mut problems) {
                record::validate_each_within(&record, &plausibility, |v| {
                    let mut message = v.reason.to_string();
                    if looks_about_com(&record, &plausibility, v.field) {
                        message.push_str(
                            "; the file gives inertia about the part's frame origin, and these \
                             values are a physical inertia about the centre of mass: if that is \
                             what they are, add m (|c|² E − c cᵀ) (Steiner)",
                        );
                    }
                    problems.push(Problem {
                        module: Some(format!("{} (serial {})", printable(&v.name), v.serial)),
                        field: v.field.to_string(),
                        message,
                    })
                });
                modules.push(ModuleEntry {
                    name: m.name.clone(),
                    record,
                });
            }
        }
        check_unique(&modules, &mut problems);
        let assemblies = check_assemblies(&file.assembly, &modules, &mut problems);
        if !problems.is_empty() {
            return Err(CharacterizationError::Invalid {
                origin: origin.to_string(),
                problems,
            });
        }
        Ok(Self {
            origin: origin.to_string(),
            modules,
            assemblies,
            plausibility,
        })
    }

    /// The plausible ranges of the file (its `[plausibility]` table, else [`Plausibility::HARD`]).
    pub fn plausibility(&self) -> Plausibility {
        self.plausibility
    }

    /// Where the file came from (as given to `load`/`parse`).
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// Every module, in file order.
    pub fn modules(&self) -> &[ModuleEntry] {
        &self.modules
    }

    /// The record of the module called `name`.
    pub fn module(&self, name: &str) -> Option<&ModuleRecord> {
        self.modules
            .iter()
            .find(|m| m.name == name)
            .map(|m| &m.record)
    }

    /// Assembly names, in file order.
    pub fn assembly_names(&self) -> impl Iterator<Item = &str> {
        self.assemblies.iter().map(|a| a.name.as_str())
    }

    /// Every assembly, in file order.
    pub fn assemblies(&self) -> &[AssemblyEntry] {
        &self.assemblies
    }

    /// The records of assembly `name` in chain order, base first. Each record went through
    /// [`record::encode`] → [`record::decode`], so it is exactly what the module would serve.
    pub fn assembly(&self, name: &str) -> Result<Vec<ModuleRecord>, CharacterizationError> {
        let asm = self
            .assemblies
            .iter()
            .find(|a| a.name == name)
            .ok_or_else(|| CharacterizationError::UnknownAssembly {
                origin: self.origin.clone(),
                name: name.to_string(),
                available: self
                    .assemblies
                    .iter()
                    .map(|a| a.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        asm.modules
            .iter()
            .map(|m| {
                // Assembly members were checked at parse time.
                let rec = self
                    .module(m)
                    .ok_or_else(|| CharacterizationError::MissingModule {
                        origin: self.origin.clone(),
                        assembly: name.to_string(),
                        module: m.clone(),
                    })?;
                round_trip(rec).map_err(|cause| CharacterizationError::RoundTrip {
                    origin: self.origin.clone(),
                    module: m.clone(),
                    cause,
                })
            })
            .collect()
    }
}

/// Load `path` and return the records of `assembly`, base first (see [`CharacterizationFile::assembly`]).
pub fn load_assembly(
    path: &Path,
    assembly: &str,
) -> Result<Vec<ModuleRecord>, CharacterizationError> {
    CharacterizationFile::load(path)?.assembly(assembly)
}

/// Why [`round_trip`] failed: the encoder or the decoder refused (a bug for a parsed record).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RoundTripError {
    /// `record::encode` refused the record.
    #[error("encode: {0}")]
    Encode(record::EncodeError),
    /// `record::decode` refused the encoded bytes.
    #[error("decode: {0}")]
    Decode(record::DecodeError),
}

/// Encode and decode `rec`: the record exactly as a module stores and serves it.
pub fn round_trip(rec: &ModuleRecord) -> Result<ModuleRecord, RoundTripError> {
    let mut buf = [0u8; record::MAX_ENCODED_LEN];
    let n = record::encode(rec, &mut buf).map_err(RoundTripError::Encode)?;
    record::decode(&buf[..n]).map_err(RoundTripError::Decode)
}

// ---------------------------------------------------------------------------------------------
// TOML error location

/// The `[plausibility]` table: each bound finite, > 0 and at most the hard bound.
fn plausibility(t: Option<&PlausibilityToml>, problems: &mut Vec<Problem>) -> Plausibility {
    let hard = Plausibility::HARD;
    let Some(t) = t else {
        return hard;
    };
    let mut bound = |field: &str, v: Option<f64>, max: f64, unit: &str| match v {
        None => max,
        Some(v) if v.is_finite() && v > 0.0 && v <= max => v,
        Some(v) => {
            problems.push(Problem {
                module: None,
                field: format!("plausibility.{field}"),
                message: format!(
                    "{v} is out of range 0 < value <= {max} {unit} (the hard bound every module's firmware enforces; a file may only tighten it)"
                ),
            });
            max
        }
    };
    Plausibility {
        max_length_m: bound("max_length_m", t.max_length_m, hard.max_length_m, "m"),
        max_mass_kg: bound("max_mass_kg", t.max_mass_kg, hard.max_mass_kg, "kg"),
    }
}

fn module_label_from_table(t: &toml::Table) -> String {
    let name = t
        .get("name")
        .and_then(|v| v.as_str())
        .map(|n| printable(n).to_string());
    let name = name.as_deref();
    let serial = t.get("serial").and_then(|v| v.as_integer());
    match (name, serial) {
        (Some(n), Some(s)) => format!("{n} (serial {s})"),
        (Some(n), None) => n.to_string(),
        (None, Some(s)) => format!("(serial {s})"),
        (None, None) => "(unnamed)".to_string(),
    }
}

/// A problem from a TOML error: line/column from its span; the field path is the enclosing
/// `[section]` header plus the key on the error's line, where those can be read.
fn toml_problem(text: &str, module: Option<String>, e: &toml::de::Error) -> Problem {
    let Some(span) = e.span() else {
        return Problem {
            module,
            field: String::new(),
            message: e.message().to_string(),
        };
    };
    let start = span.start.min(text.len());
    let before = &text[..start];
    let line = before.matches('\n').count() + 1;
    let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    let line_text = text[start - (column - 1)..].lines().next().unwrap_or("");
    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
    let section = text[..line_end]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim().to_string());
    let key = line_text
        .split_once('=')
        .map(|(k, _)| k.trim().to_string())
        .filter(|k| !k.is_empty() && !k.starts_with('['));
    let section = section.map(|s| s.strip_prefix("module.").unwrap_or(&s).to_string());
    let field = match (section.as_deref(), key) {
        (Some("module") | None, Some(k)) => k,
        (Some(s), Some(k)) if module.is_some() => format!("{s}.{k}"),
        (Some(s), None) if module.is_some() && s != "module" => s.to_string(),
        (_, Some(k)) => k,
        _ => String::new(),
    };
    Problem {
        module,
        field,
        message: format!("{} (line {line}, column {column})", e.message().trim_end()),
    }
}

// ---------------------------------------------------------------------------------------------
// TOML → record

/// f64 from the file → f32 of the record. Out-of-range values become ±inf and are then reported by
/// validation as not finite.
fn r(v: f64) -> f32 {
    v as f32
}

fn inertia(
    m: &[[f64; 3]; 3],
    label: &str,
    field: &'static str,
    problems: &mut Vec<Problem>,
) -> Inertia {
    let scale = m.iter().flatten().fold(0.0f64, |a, &v| a.max(v.abs()));
    for (rr, c) in [(0usize, 1usize), (0, 2), (1, 2)] {
        let (u, l) = (m[rr][c], m[c][rr]);
        if u.is_finite() && l.is_finite() && (u - l).abs() > SYMMETRY_REL_TOL * scale {
            problems.push(Problem {
                module: Some(label.to_string()),
                field: field.to_string(),
                message: format!(
                    "inertia tensor is not symmetric: [{rr}][{c}] = {u} but [{c}][{rr}] = {l}"
                ),
            });
        }
    }
    Inertia {
        xx: r(m[0][0]),
        yy: r(m[1][1]),
        zz: r(m[2][2]),
        xy: r(m[0][1]),
        xz: r(m[0][2]),
        yz: r(m[1][2]),
    }
}

fn part(p: &PartToml, label: &str, field: &'static str, problems: &mut Vec<Problem>) -> Part {
    Part {
        kinematics: PartKinematics {
            a: r(p.a),
            alpha: r(p.alpha),
            p: r(p.p),
            n: r(p.n),
            delta: r(p.delta),
        },
        mass: MassProperties {
            mass: r(p.mass),
            com: p.com.map(r),
            inertia: inertia(&p.inertia, label, field, problems),
        },
    }
}

fn to_record(m: &ModuleToml, problems: &mut Vec<Problem>) -> Option<ModuleRecord> {
    let label = format!("{} (serial {})", printable(&m.name), m.serial);
    let mut problem = |field: &str, message: String| {
        problems.push(Problem {
            module: Some(label.clone()),
            field: field.to_string(),
            message,
        })
    };
    let name = match ModuleName::try_from(m.name.as_str()) {
        Ok(n) => n,
        Err(_) => {
            problem(
                "name",
                format!(
                    "{:?} is {} bytes long, at most {} allowed",
                    m.name,
                    m.name.len(),
                    record::NAME_LEN
                ),
            );
            // Keep the longest prefix that fits so later messages still name the module.
            let mut n = ModuleName::new();
            for c in m.name.chars() {
                if n.push(c).is_err() {
                    break;
                }
            }
            n
        }
    };
    let (is_joint, kind) = match m.kind {
        KindToml::Joint => (true, record::ModuleKind::Joint),
        KindToml::Link => (false, record::ModuleKind::Link),
        KindToml::EndEffector => (false, record::ModuleKind::EndEffector),
    };
    let kind_name = match m.kind {
        KindToml::Joint => "joint",
        KindToml::Link => "link",
        KindToml::EndEffector => "end_effector",
    };
    let required: &[(&str, bool)] = if is_joint {
        &[
            ("proximal", m.proximal.is_some()),
            ("joint", m.joint.is_some()),
            ("distal", m.distal.is_some()),
        ]
    } else {
        &[("link", m.link.is_some())]
    };
    for (section, present) in required {
        if !present {
            problem(
                section,
                format!("missing [module.{section}] table, required for kind = \"{kind_name}\""),
            );
        }
    }
    let forbidden: &[(&str, bool)] = if is_joint {
        &[("link", m.link.is_some())]
    } else {
        &[
            ("proximal", m.proximal.is_some()),
            ("joint", m.joint.is_some()),
            ("distal", m.distal.is_some()),
        ]
    };
    for (section, present) in forbidden {
        if *present {
            problem(
                section,
                format!("[module.{section}] is not allowed for kind = \"{kind_name}\""),
            );
        }
    }
    let identity = Identity {
        vendor_id: m.vendor_id.unwrap_or(DEFAULT_VENDOR_ID),
        product_code: m.product_code.unwrap_or_else(|| default_product_code(kind)),
        revision: m.revision.unwrap_or(DEFAULT_REVISION),
        serial: m.serial,
    };
    let body = match (m.kind, &m.proximal, &m.joint, &m.distal, &m.link) {
        (KindToml::Joint, Some(px), Some(j), Some(ds), _) => {
            let torque_limit = j
                .torque_limit
                .unwrap_or(j.torque_constant * j.gear_ratio * j.current_limit);
            ModuleBody::Joint(JointModule {
                proximal: part(px, &label, "proximal.inertia", problems),
                joint: JointData {
                    joint_type: match j.joint_type {
                        JointTypeToml::Revolute => JointType::Revolute,
                        JointTypeToml::Prismatic => JointType::Prismatic,
                    },
                    delta: r(j.delta),
                    lower_limit: r(j.lower_limit),
                    upper_limit: r(j.upper_limit),
                    velocity_limit: r(j.velocity_limit.unwrap_or(DEFAULT_VELOCITY_LIMIT)),
                    torque_limit: r(torque_limit),
                    current_limit: r(j.current_limit),
                    rotor_inertia: r(j.rotor_inertia),
                    gear_ratio: r(j.gear_ratio),
                    viscous_friction: r(j.viscous_friction),
                    coulomb_friction: r(j.coulomb_friction),
                    torque_constant: r(j.torque_constant),
                    rated_torque: r(j.rated_torque.unwrap_or(torque_limit)),
                },
                distal: part(ds, &label, "distal.inertia", problems),
            })
        }
        (KindToml::Link | KindToml::EndEffector, _, _, _, Some(l)) => {
            let link = LinkModule {
                a: r(l.a),
                alpha: r(l.alpha),
                p: r(l.p),
                n: r(l.n),
                delta_in: r(l.delta_in),
                delta_out: r(l.delta_out),
                mass: MassProperties {
                    mass: r(l.mass),
                    com: l.com.map(r),
                    inertia: inertia(&l.inertia, &label, "link.inertia", problems),
                },
            };
            if matches!(m.kind, KindToml::Link) {
                ModuleBody::Link(link)
            } else {
                ModuleBody::EndEffector(link)
            }
        }
        _ => return None,
    };
    // Structural problems were recorded; the record is still returned so validation reports the rest.
    Some(ModuleRecord {
        identity,
        name,
        body,
    })
}

fn check_unique(modules: &[ModuleEntry], problems: &mut Vec<Problem>) {
    let mut serials: HashMap<u32, &str> = HashMap::new();
    let mut names: HashMap<&str, u32> = HashMap::new();
    for m in modules {
        let label = format!(
            "{} (serial {})",
            printable(&m.name),
            m.record.identity.serial
        );
        if let Some(first) = serials.insert(m.record.identity.serial, &m.name) {
            problems.push(Problem {
                module: Some(label.clone()),
                field: "serial".into(),
                message: format!(
                    "duplicate serial {}, also used by module {}",
                    m.record.identity.serial,
                    printable(first)
                ),
            });
        }
        if let Some(first) = names.insert(&m.name, m.record.identity.serial) {
            problems.push(Problem {
                module: Some(label),
                field: "name".into(),
                message: format!(
                    "duplicate module name {:?}, also used by serial {first}",
                    m.name
                ),
            });
        }
    }
}

fn check_assemblies(
    assemblies: &[AssemblyToml],
    modules: &[ModuleEntry],
    problems: &mut Vec<Problem>,
) -> Vec<AssemblyEntry> {
    let mut seen_names: Vec<&str> = Vec::new();
    for a in assemblies {
        let field = format!("assembly {}", printable(&a.name));
        let mut problem = |message: String| {
            problems.push(Problem {
                module: None,
                field: field.clone(),
                message,
            })
        };
        if seen_names.contains(&a.name.as_str()) {
            problem(format!("duplicate assembly name {:?}", a.name));
        }
        seen_names.push(&a.name);
        if let Some((offset, ch)) = a
            .name
            .char_indices()
            .find(|&(_, c)| !record::is_printable_char(c))
        {
            problem(format!(
                "name contains the non-printable character {} at byte offset {offset}",
                ch.escape_unicode()
            ));
        }
        if a.modules.is_empty() {
            problem("assembly has no modules".into());
        }
        for (i, m) in a.modules.iter().enumerate() {
            if !modules.iter().any(|e| &e.name == m) {
                problem(format!("modules[{i}] names unknown module {m:?}"));
            }
            if a.modules[..i].contains(m) {
                problem(format!("modules[{i}]: module {m:?} appears more than once"));
            }
        }
    }
    assemblies
        .iter()
        .map(|a| AssemblyEntry {
            name: a.name.clone(),
            modules: a.modules.clone(),
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Record → JSON with the TOML field names

fn inertia_json(i: &Inertia) -> serde_json::Value {
    json!(i.to_matrix())
}

fn part_json(p: &Part) -> serde_json::Value {
    let k = &p.kinematics;
    json!({
        "a": k.a, "alpha": k.alpha, "p": k.p, "n": k.n, "delta": k.delta,
        "mass": p.mass.mass, "com": p.mass.com, "inertia": inertia_json(&p.mass.inertia),
    })
}

/// The record as JSON with the field names of the characterization file (numbers are the stored f32
/// values, printed in their shortest round-trip form).
pub fn record_to_toml_json(rec: &ModuleRecord) -> serde_json::Value {
    let kind = match rec.kind() {
        record::ModuleKind::Joint => "joint",
        record::ModuleKind::Link => "link",
        record::ModuleKind::EndEffector => "end_effector",
    };
    let mut v = json!({
        "name": rec.name.as_str(),
        "kind": kind,
        "serial": rec.identity.serial,
        "vendor_id": rec.identity.vendor_id,
        "product_code": rec.identity.product_code,
        "revision": rec.identity.revision,
    });
    match &rec.body {
        ModuleBody::Joint(j) => {
            let d = &j.joint;
            v["proximal"] = part_json(&j.proximal);
            v["distal"] = part_json(&j.distal);
            v["joint"] = json!({
                "type": match d.joint_type { JointType::Revolute => "revolute", JointType::Prismatic => "prismatic" },
                "delta": d.delta,
                "lower_limit": d.lower_limit,
                "upper_limit": d.upper_limit,
                "velocity_limit": d.velocity_limit,
                "torque_limit": d.torque_limit,
                "rated_torque": d.rated_torque,
                "rotor_inertia": d.rotor_inertia,
                "gear_ratio": d.gear_ratio,
                "viscous_friction": d.viscous_friction,
                "coulomb_friction": d.coulomb_friction,
                "torque_constant": d.torque_constant,
                "current_limit": d.current_limit,
            });
        }
        ModuleBody::Link(l) | ModuleBody::EndEffector(l) => {
            v["link"] = json!({
                "a": l.a, "alpha": l.alpha, "p": l.p, "n": l.n,
                "delta_in": l.delta_in, "delta_out": l.delta_out,
                "mass": l.mass.mass, "com": l.mass.com, "inertia": inertia_json(&l.mass.inertia),
            });
        }
    }
    shortest_f32(&mut v);
    v
}

/// Every float of `v` holds an f32 widened to f64; print it as the shortest decimal that reads back
/// as the same f32 (`0.018`, not `0.017999999225139618`). Non-finite values are already `null`.
fn shortest_f32(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Number(n) if n.is_f64() => {
            if let Some(x) = n.as_f64() {
                let short: f64 = (x as f32).to_string().parse().unwrap_or(x);
                if let Some(s) = serde_json::Number::from_f64(short) {
                    *n = s;
                }
            }
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(shortest_f32),
        serde_json::Value::Object(o) => o.values_mut().for_each(shortest_f32),
        _ => {}
    }
}

/// Records as a characterization file (TOML): a comment block `header` (each line prefixed with
/// `# `), then one `[[module]]` per record with every field given explicitly (no defaults), the
/// stored f32 values in their shortest form. [`CharacterizationFile::parse`] reads it back to the
/// same records (`modrob record read` writes this; `modrob record check` accepts it).
pub fn records_to_toml(recs: &[ModuleRecord], header: &str) -> Result<String, toml::ser::Error> {
    let modules: Vec<serde_json::Value> = recs.iter().map(record_to_toml_json).collect();
    let body = toml::to_string(&json!({ "module": modules }))?;
    let mut out = String::new();
    for line in header.lines() {
        out.push_str("# ");
        out.push_str(line);
        out.push('\n');
    }
    if !header.is_empty() {
        out.push('\n');
    }
    out.push_str(&body);
    Ok(out)
}
