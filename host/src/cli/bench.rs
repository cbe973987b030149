//! `modrob bench …`: benchmarks that print measured figures (never asserted in tests).

use clap::Subcommand;
use std::process::ExitCode;

pub mod dynamics;
pub mod loop_;

#[derive(Debug, Subcommand)]
pub enum BenchCmd {
    /// ns per call of the dynamics algorithms.
    Dynamics(dynamics::BenchDynamicsArgs),
    /// The two-process real-time loop over iceoryx2 (round trip, jitter, misses, CPU).
    Loop(loop_::BenchLoopArgs),
}

pub fn run(cmd: BenchCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        BenchCmd::Dynamics(a) => dynamics::run(a),
        BenchCmd::Loop(a) => loop_::run(a),
    }
}
