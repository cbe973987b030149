//! `modrob bench …`: benchmarks that print measured figures (never asserted in tests).

use clap::Subcommand;
use std::process::ExitCode;

pub mod dynamics;

#[derive(Debug, Subcommand)]
pub enum BenchCmd {
    /// ns per call of the dynamics algorithms.
    Dynamics(dynamics::BenchDynamicsArgs),
}

pub fn run(cmd: BenchCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCmd::Dynamics(a) => dynamics::run(a),
    }
}
