//! `modrob bench swarm [--seeds N] [--first S] [--jobs J]`: the seeded swarm campaign of
//! `modrob_lab::swarm` over many seeds — the outcome table (count per outcome), the record-write
//! results, and every violating seed with its fault mix and replay command. Exit status 1 if
//! any seed violated an invariant. Build with `--release` for large N.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant as WallInstant;

use modrob_lab::swarm::{run_seeds, table};
use modrob_records::characterization::CharacterizationFile;

#[derive(Debug, clap::Args)]
pub struct BenchSwarmArgs {
    /// Characterization file (modules and assemblies to draw from).
    #[arg(long, default_value = modrob_records::BUNDLED_LWA4P_NAME)]
    pub modules: PathBuf,
    /// Number of seeds (1..=10000000).
    #[arg(long, default_value_t = 2000, value_parser = crate::cli::args::int::<u64>(1, 10_000_000, "N", "seeds"))]
    pub seeds: u64,
    /// First seed (0..=2^63: the campaign's seeds are `first..first + seeds`).
    #[arg(long, default_value_t = 0, value_parser = crate::cli::args::int::<u64>(0, 1 << 63, "SEED", ""))]
    pub first: u64,
    /// Worker threads (1..=64; default: available cores).
    #[arg(long, value_parser = crate::cli::args::int::<u64>(1, 64, "J", "threads"))]
    pub jobs: Option<u64>,
    /// Print every seed: fault mix, outcome, the message that ended it.
    #[arg(long)]
    pub each_seed: bool,
}

pub fn run(a: BenchSwarmArgs) -> anyhow::Result<ExitCode> {
    let file = CharacterizationFile::load(&a.modules)?;
    let jobs = a.jobs.map_or_else(
        || std::thread::available_parallelism().map_or(1, |n| n.get()),
        |j| j as usize,
    );
    let Some(_) = a.first.checked_add(a.seeds) else {
        anyhow::bail!("--first {} + --seeds {} overflows u64", a.first, a.seeds);
    };
    let wall = WallInstant::now();
    let runs = run_seeds(a.first, a.seeds, jobs, &file);
    let wall_s = wall.elapsed().as_secs_f64();
    let virtual_s: f64 = runs.iter().map(|r| r.virtual_s).sum();
    println!(
        "swarm: seeds {}..{} on {jobs} thread(s), {wall_s:.1} s wall, {virtual_s:.1} s simulated ({:.1} ms wall per seed per thread)",
        a.first,
        a.first + a.seeds,
        wall_s * 1e3 * jobs as f64 / a.seeds as f64
    );
    if a.each_seed {
        for r in &runs {
            println!(
                "{}\n    -> {} | {}",
                r.mix,
                r.outcome,
                r.detail.as_deref().unwrap_or("-")
            );
        }
    }
    print!("{}", table(&runs));
    let bad: Vec<_> = runs.iter().filter(|r| !r.violations.is_empty()).collect();
    for r in &bad {
        print!("{}", r.report());
    }
    Ok(if bad.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
