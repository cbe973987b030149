//! # modrob-records — module records from characterization files
//!
//! [`characterization`]: TOML characterization files (`data/modules/*.toml`) → validated
//! `protocol::record::ModuleRecord`s, with the defaults of optional fields; [`input`]: reading
//! files up to a size limit, range-checked durations. No model, no bus.

pub mod characterization;
pub mod input;

/// What messages call the bundled characterization file, and the path that stands for it: every
/// `--modules` defaults to it, and [`characterization::CharacterizationFile::load`] reads the copy
/// compiled into the binary ([`BUNDLED_LWA4P_TOML`]) when given this path, so a copied binary
/// works from any directory. (A real file of this name is never read.)
pub const BUNDLED_LWA4P_NAME: &str = "<bundled schunk-lwa4p.toml>";

/// The bundled characterization file of the Schunk LWA-4P, `data/modules/schunk-lwa4p.toml` of
/// the repository, compiled in.
pub const BUNDLED_LWA4P_TOML: &str = include_str!("../../../data/modules/schunk-lwa4p.toml");

/// The path standing for the bundled LWA-4P file ([`BUNDLED_LWA4P_NAME`]), the default of every
/// `--modules`.
pub fn default_modules() -> std::path::PathBuf {
    std::path::PathBuf::from(BUNDLED_LWA4P_NAME)
}

/// Whether `path` stands for the bundled file rather than a file on disk.
pub fn is_bundled(path: &std::path::Path) -> bool {
    path == std::path::Path::new(BUNDLED_LWA4P_NAME)
}
