//! `modrob model`.

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct ModelArgs {}

pub fn run(_args: ModelArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`modrob model` is not implemented yet")
}
