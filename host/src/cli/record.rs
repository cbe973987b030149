//! `modrob record check|encode|decode`.

use clap::Subcommand;
use std::process::ExitCode;

#[derive(Debug, Subcommand)]
pub enum RecordCmd {
    /// Validate every module and assembly of a characterization file.
    Check { file: std::path::PathBuf },
}

pub fn run(_cmd: RecordCmd) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`modrob record` is not implemented yet")
}
