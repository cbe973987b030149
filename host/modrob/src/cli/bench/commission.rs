//! `modrob bench commission [--json]`: commissioning an assembly (default LWA-4P assembly I,
//! 9 modules) on the simulated 1 Mbit/s bus, the host knowing nothing — bus time from the NMT
//! reset to the last record in, against the lower bound of `protocol::master::bound` (the
//! frames no master can avoid, unstuffed), the ratio, frames, host CPU time (synthesis
//! included, the simulated modules excluded: see `modrob_canopen::commission::pump`). Run
//! `--runs` times on fresh assemblies; bus time and frames are deterministic, CPU time is
//! reported as median and max. Build with `--release`.

use std::path::PathBuf;
use std::process::ExitCode;

use protocol::master::bound::commission_bound;
use protocol::record::{self, MAX_ENCODED_LEN};
use serde::Serialize;
use sim::assembly::{AssemblyOptions, SimAssembly};

use modrob_canopen::commission::{CommissionOptions, commission};
use modrob_lab::sim_bus::SimBus;
use modrob_records::characterization::load_assembly;

#[derive(Debug, clap::Args)]
pub struct BenchCommissionArgs {
    /// Characterization file.
    #[arg(long, default_value = modrob_records::BUNDLED_LWA4P_NAME)]
    pub modules: PathBuf,
    /// Assembly name.
    #[arg(long, default_value = "I")]
    pub assembly: String,
    /// Runs per configuration.
    #[arg(long, default_value_t = 21, value_parser = crate::cli::args::int::<usize>(1, 100_000, "N", "runs"))]
    pub runs: usize,
    /// JSON output.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Row {
    config: String,
    bus_ms: f64,
    /// Bus time from the NMT reset to the last record in (what the bound covers).
    last_record_ms: f64,
    bound_ms: f64,
    ratio: f64,
    frames: u64,
    bound_frames: u64,
    phases: Vec<(String, f64)>,
    cpu_ms_median: f64,
    cpu_ms_max: f64,
    wall_ms_median: f64,
}

pub fn run(a: BenchCommissionArgs) -> anyhow::Result<ExitCode> {
    let recs = load_assembly(&a.modules, &a.assembly)?;
    let mut lens = Vec::new();
    for r in &recs {
        let mut b = vec![0u8; MAX_ENCODED_LEN];
        lens.push(record::encode(r, &mut b)?);
    }
    const BITRATE: u32 = 1_000_000;
    let bound = commission_bound(&lens);
    let bound_ms = bound.micros_at(BITRATE) as f64 / 1e3;
    let bound_frames = u64::from(bound.frames);
    let mut rows = Vec::new();
    let opts = CommissionOptions::virtual_time();
    let mut cpu = Vec::new();
    let mut wall = Vec::new();
    let mut last = None;
    for run in 0..a.runs.max(1) {
        let mut asm = SimAssembly::new(
            &recs,
            AssemblyOptions {
                seed: run as u64,
                ..AssemblyOptions::default()
            },
        )?;
        let c = commission(&mut SimBus(&mut asm), &opts)?;
        cpu.push(c.timing.cpu_ms);
        wall.push(c.timing.wall_ms);
        last = Some(c);
    }
    if let Some(c) = last {
        cpu.sort_by(f64::total_cmp);
        wall.sort_by(f64::total_cmp);
        let t = &c.timing;
        rows.push(Row {
            config: "no hints".to_string(),
            bus_ms: t.bus_ms,
            last_record_ms: t.last_record_ms,
            bound_ms,
            ratio: t.last_record_ms / bound_ms,
            frames: t.frames,
            bound_frames,
            phases: t.phases.clone(),
            cpu_ms_median: cpu[cpu.len() / 2],
            cpu_ms_max: cpu[cpu.len() - 1],
            wall_ms_median: wall[wall.len() / 2],
        });
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "assembly": a.assembly,
                "modules": recs.len(),
                "bound": {
                    "total_ms": bound_ms,
                    "frames": bound.frames,
                    "bits": bound.bits,
                },
                "runs": rows,
            }))?
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "commissioning assembly {} ({} modules), simulated 1 Mbit/s bus, {} runs",
        a.assembly,
        recs.len(),
        a.runs.max(1)
    );
    println!(
        "lower bound (protocol::master::bound): {bound_ms:.3} ms ({} frames, {} bits unstuffed)",
        bound.frames, bound.bits
    );
    for r in &rows {
        println!(
            "{:<10} reset -> last record {:.3} ms = {:.3}x bound; whole run {:.3} ms, {} frames; host CPU median {:.3} ms, max {:.3} ms; wall median {:.2} ms",
            r.config,
            r.last_record_ms,
            r.ratio,
            r.bus_ms,
            r.frames,
            r.cpu_ms_median,
            r.cpu_ms_max,
            r.wall_ms_median
        );
        let p: Vec<String> = r
            .phases
            .iter()
            .map(|(k, v)| format!("{k} {v:.3}"))
            .collect();
        println!("{:<10} phases (bus ms): {}", "", p.join(", "));
    }
    Ok(ExitCode::SUCCESS)
}
