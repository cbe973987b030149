//! `modrob dynamics`.

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct DynamicsArgs {}

pub fn run(_args: DynamicsArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`modrob dynamics` is not implemented yet")
}
