//! # modrob-records — module records from characterization files
//!
//! [`characterization`]: TOML characterization files (`data/modules/*.toml`) → validated
//! `protocol::record::ModuleRecord`s, with the defaults of optional fields; [`input`]: reading
//! files up to a size limit, range-checked durations. No model, no bus.

pub mod characterization;
pub mod input;

/// The bundled characterization file of the Schunk LWA-4P (`data/modules/schunk-lwa4p.toml`),
/// the default of every `--modules`.
pub fn default_modules() -> std::path::PathBuf {
    std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../data/modules/schunk-lwa4p.toml"
    ))
}
