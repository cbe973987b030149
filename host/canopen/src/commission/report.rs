//! The JSON of `modrob commission --json` and the readable report.
//!
//! `{"modules": [{"node_id", "serial", "name", "kind", "record_version"}…] (base first),
//!   "model": {…the JSON of `modrob model --json`…},
//!   "timing": {"bus_ms", "frames", "wall_ms", "cpu_ms", "phases": {"<phase>": bus ms…}}}`

use std::fmt::Write as _;

use protocol::record::ModuleKind;
use serde::Serialize;
use serde::ser::SerializeMap;

use super::{Commissioned, Timing};
use modrob_model::json::ModelJson;

/// The characterization-file name of a module kind.
pub fn kind_name(k: ModuleKind) -> &'static str {
    match k {
        ModuleKind::Joint => "joint",
        ModuleKind::Link => "link",
        ModuleKind::EndEffector => "end_effector",
    }
}

/// One module.
#[derive(Clone, Debug, Serialize)]
pub struct ModuleJson {
    /// Node-ID.
    pub node_id: u8,
    /// Serial.
    pub serial: u32,
    /// Name.
    pub name: String,
    /// `joint`, `link` or `end_effector`.
    pub kind: &'static str,
    /// Record version byte.
    pub record_version: u8,
}

/// Phases as an ordered JSON object.
#[derive(Clone, Debug)]
pub struct Phases(pub Vec<(String, f64)>);

impl Serialize for Phases {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

/// Timing.
#[derive(Clone, Debug, Serialize)]
pub struct TimingJson {
    /// Bus time, ms.
    pub bus_ms: f64,
    /// Frames.
    pub frames: u64,
    /// Wall time, ms.
    pub wall_ms: f64,
    /// Host CPU time, ms.
    pub cpu_ms: f64,
    /// Bus ms per phase.
    pub phases: Phases,
}

impl From<&Timing> for TimingJson {
    fn from(t: &Timing) -> Self {
        TimingJson {
            bus_ms: t.bus_ms,
            frames: t.frames,
            wall_ms: t.wall_ms,
            cpu_ms: t.cpu_ms,
            phases: Phases(t.phases.clone()),
        }
    }
}

/// The whole object.
#[derive(Clone, Debug, Serialize)]
pub struct CommissionJson {
    /// Modules, base first.
    pub modules: Vec<ModuleJson>,
    /// Exactly `ModelJson::new(assembly, model)`, the object of `modrob model --json`.
    pub model: ModelJson,
    /// Timing.
    pub timing: TimingJson,
}

impl CommissionJson {
    /// `assembly`: the name put in the model object (the assembly name on the simulated bus).
    pub fn new(assembly: &str, c: &Commissioned) -> Self {
        CommissionJson {
            modules: c
                .modules
                .iter()
                .map(|m| ModuleJson {
                    node_id: m.node_id,
                    serial: m.serial,
                    name: m.name.clone(),
                    kind: kind_name(m.kind),
                    record_version: m.record_version,
                })
                .collect(),
            model: ModelJson::new(assembly, &c.model),
            timing: TimingJson::from(&c.timing),
        }
    }
}

/// The readable report.
pub fn text(c: &Commissioned) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "commissioned {} modules, {} joints",
        c.modules.len(),
        c.model.dof()
    );
    let _ = writeln!(
        s,
        "  node  serial      name              kind          record"
    );
    for m in &c.modules {
        let _ = writeln!(
            s,
            "  {:>4}  {:<10}  {:<16}  {:<12}  v{} {} B",
            m.node_id,
            m.serial,
            // Validated as printable at upload; escaped again here as it came from a bus.
            protocol::record::printable(&m.name).to_string(),
            kind_name(m.kind),
            m.record_version,
            m.record_len
        );
    }
    let t = &c.timing;
    let _ = writeln!(
        s,
        "bus {:.3} ms, {} frames, host CPU {:.3} ms, wall {:.1} ms, {} attempt(s)",
        t.bus_ms, t.frames, t.cpu_ms, t.wall_ms, t.attempts
    );
    let phases: Vec<String> = t
        .phases
        .iter()
        .map(|(k, v)| format!("{k} {v:.3}"))
        .collect();
    let _ = writeln!(s, "phases (bus ms): {}", phases.join(", "));
    for n in &c.notes {
        let _ = writeln!(s, "note: {n}");
    }
    for w in c.model.warnings() {
        let _ = writeln!(s, "warning: {w}");
    }
    s
}
