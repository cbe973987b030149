//! Shared helpers for modrob's end-to-end tests (`tests/tests/*.rs`).

/// Path of the bundled LWA-4P characterization file.
pub fn lwa4p_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/modules/schunk-lwa4p.toml")
}

pub mod master_pump;
