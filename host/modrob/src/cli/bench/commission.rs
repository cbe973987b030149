//! `modrob bench commission [--json]`: commissioning an assembly (default LWA-4P assembly I,
//! 9 modules) on the simulated 1 Mbit/s bus — bus time against the lower bound of
//! `modrob_canopen::commission::bound`, frames, host CPU time (synthesis included, the simulated modules
//! excluded: see `modrob_canopen::commission::link`). Each configuration is run `--runs` times on fresh
//! assemblies; bus time and frames are deterministic, CPU time is reported as median and max.
//! Build with `--release`.

use std::path::PathBuf;
use std::process::ExitCode;

use protocol::record::{self, MAX_ENCODED_LEN};
use protocol::wire::lss::LssAddress;
use serde::Serialize;
use sim::assembly::{AssemblyOptions, SimAssembly};

use crate::cli::commission::load_known;
use modrob_canopen::commission::bound::lower_bound;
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
    /// Bus time of reset + addressing + boot-up + upload (what the bound covers).
    bus_ms_bounded_phases: f64,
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
    let mut enc = Vec::new();
    for r in &recs {
        let mut b = vec![0u8; MAX_ENCODED_LEN];
        let n = record::encode(r, &mut b)?;
        b.truncate(n);
        enc.push((LssAddress::from(r.identity), b));
    }
    let mods: Vec<(LssAddress, &[u8])> = enc.iter().map(|(a, b)| (*a, b.as_slice())).collect();
    let bound = lower_bound(&mods, 1_000_000);
    let mut rows = Vec::new();
    let plain = CommissionOptions::virtual_time();
    let file = a.modules.display().to_string();
    let mut known = CommissionOptions::virtual_time();
    load_known(&file)?.apply(&mut known);
    let mut intended = CommissionOptions::virtual_time();
    load_known(&format!("{file}#{}", a.assembly))?.apply(&mut intended);
    for (name, opts) in [
        ("no hints".to_string(), plain),
        ("--known FILE (order unknown)".to_string(), known),
        (
            format!("--known FILE#{} (intended order)", a.assembly),
            intended,
        ),
    ] {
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
        let Some(c) = last else { continue };
        cpu.sort_by(f64::total_cmp);
        wall.sort_by(f64::total_cmp);
        let t = &c.timing;
        let bounded: f64 = t
            .phases
            .iter()
            .filter(|(p, _)| matches!(p.as_str(), "reset" | "addressing" | "boot-up" | "upload"))
            .map(|(_, v)| v)
            .sum();
        rows.push(Row {
            config: name.to_string(),
            bus_ms: t.bus_ms,
            bus_ms_bounded_phases: bounded,
            bound_ms: bound.total_ms(),
            ratio: bounded / bound.total_ms(),
            frames: t.frames,
            bound_frames: bound.frames,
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
                    "nmt_ms": bound.nmt_ns as f64 / 1e6,
                    "addressing_ms": bound.addressing_ns as f64 / 1e6,
                    "records_ms": bound.records_ns as f64 / 1e6,
                    "total_ms": bound.total_ms(),
                    "frames": bound.frames,
                },
                "runs": rows,
            }))?
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "commissioning assembly {} ({} modules), simulated 1 Mbit/s bus, {} runs each",
        a.assembly,
        recs.len(),
        a.runs.max(1)
    );
    println!(
        "lower bound: {:.3} ms ({} frames: NMT {:.3} ms, addressing {:.3} ms, records {:.3} ms)",
        bound.total_ms(),
        bound.frames,
        bound.nmt_ns as f64 / 1e6,
        bound.addressing_ns as f64 / 1e6,
        bound.records_ns as f64 / 1e6
    );
    for r in &rows {
        println!(
            "{:<32} bus {:.3} ms (bounded phases {:.3} ms = {:.3}x bound), {} frames; host CPU median {:.3} ms, max {:.3} ms; wall median {:.2} ms",
            r.config,
            r.bus_ms,
            r.bus_ms_bounded_phases,
            r.ratio,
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
        println!("{:<32} phases (bus ms): {}", "", p.join(", "));
    }
    Ok(ExitCode::SUCCESS)
}
