//! `modrob urdf`.

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct UrdfArgs {}

pub fn run(_args: UrdfArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`modrob urdf` is not implemented yet")
}
