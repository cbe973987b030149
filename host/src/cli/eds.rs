//! `modrob eds`.

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct EdsArgs {}

pub fn run(_args: EdsArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`modrob eds` is not implemented yet")
}
