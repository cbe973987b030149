//! `modrob bench dynamics`.

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct BenchDynamicsArgs {}

pub fn run(_args: BenchDynamicsArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`modrob bench dynamics` is not implemented yet")
}
