//! `modrob bench loop`: the real-time loop over iceoryx2, two processes, the simulated arm
//! behind them, measured here and now.
//!
//! This process is the bus-cycle process (the simulated plant of `--assembly`, paced against
//! absolute deadlines); it spawns `modrob control` (same binary) as the second process, which
//! enables the arm and answers every state. Figures are taken over `--duration` s of running
//! cycles: `round_trip_us` = state published → command sent (both `CLOCK_MONOTONIC`);
//! `period_jitter_us` = |actual cycle-start interval − period|; `deadline_misses` = running
//! cycles without a fresh command by the next cycle's start; `control_ns` = the control law's
//! time per cycle as the controller measured it; `cpu_percent` = user + system CPU of both
//! processes over the wall time, percent of one core.

use std::process::{Command, ExitCode, Stdio};
use std::sync::atomic::AtomicBool;

use serde::Serialize;

use crate::cli::bus::{PlantArgs, RtArgs, sim_arm};
use crate::rt::arm::BusSpec;
use crate::rt::bus_cycle::{self, BusOptions};
use crate::rt::clock::{self, Pacing};
use crate::rt::control_loop::ControllerKind;

#[derive(Debug, clap::Args)]
pub struct BenchLoopArgs {
    /// Cycle rate, Hz.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// Seconds of running cycles to measure.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Print the JSON figures only.
    #[arg(long)]
    pub json: bool,
    /// Both processes spin instead of sleeping (bus until each deadline, controller on the
    /// state subscriber).
    #[arg(long)]
    pub busy_wait: bool,
    /// Characterization file; default: the bundled LWA-4P file.
    #[arg(long)]
    pub modules: Option<std::path::PathBuf>,
    /// Assembly.
    #[arg(long, default_value = "II")]
    pub assembly: String,
    /// Control law of the controller process.
    #[arg(long, value_enum, default_value_t = ControllerKind::Id)]
    pub controller: ControllerKind,
    #[command(flatten)]
    pub rt: RtArgs,
}

#[derive(Debug, Serialize)]
struct Quant4 {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
}

#[derive(Debug, Serialize)]
struct Quant3 {
    p50: f64,
    p99: f64,
    max: f64,
}

#[derive(Debug, Serialize)]
struct Quant2 {
    p50: u64,
    p99: u64,
}

#[derive(Debug, Serialize)]
struct LoopFigures {
    rate_hz: u32,
    cycles: u64,
    deadline_misses: u64,
    round_trip_us: Quant4,
    period_jitter_us: Quant3,
    control_ns: Quant2,
    cpu_percent: f64,
    // Context of the figures.
    overruns: u64,
    safe_stops: u64,
    busy_wait: bool,
    rt: bool,
    /// 1-minute load average when the run started (`/proc/loadavg`; this is a shared machine).
    loadavg_1m: Option<f64>,
    assembly: String,
    controller: ControllerKind,
    release_build: bool,
}

pub fn run(a: BenchLoopArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(a.duration > 0.0, "--duration must be > 0 s");
    let modules = a
        .modules
        .clone()
        .unwrap_or_else(crate::cli::model::default_modules);
    let spec = BusSpec::SimPlant {
        file: modules.clone(),
        assembly: a.assembly.clone(),
    };
    let plant = PlantArgs {
        plant_seed: None,
        encoder_noise: 0.0,
    };
    let (assembly, records, mut arm) = sim_arm(&spec, a.rate, &plant)?;
    let arm_name = format!("bench-{}", std::process::id());
    let running_cycles = (a.duration * f64::from(a.rate)).round() as u64;
    let exe = std::env::current_exe()?;
    let mut cmd = Command::new(exe);
    cmd.args([
        "control",
        "--arm",
        &arm_name,
        "--assembly",
        &a.assembly,
        "--enable",
    ])
    .arg("--modules")
    .arg(&modules)
    .args([
        "--controller",
        &format!("{:?}", a.controller).to_lowercase(),
    ])
    .args(["--duration", &format!("{}", a.duration + 10.0)])
    // A measuring run rides out stalls of the machine instead of stopping at 100 ms.
    .args(["--stall-timeout-ms", "5000"])
    .stdout(Stdio::null())
    .stderr(Stdio::inherit());
    if a.busy_wait {
        cmd.arg("--busy-wait");
    }
    if a.rt.rt {
        cmd.arg("--rt")
            .args(["--rt-priority", &a.rt.rt_priority.to_string()]);
        if let Some(c) = a.rt.cpu {
            // Controller on the other core of a 2-core machine.
            cmd.args(["--cpu", &(c ^ 1).to_string()]);
        }
    }
    let opts = BusOptions {
        arm: arm_name,
        assembly,
        model_hash: crate::rt::model_hash(&records)?,
        records: records.clone(),
        rate_hz: a.rate,
        max_missed: u32::MAX,
        max_cycles: Some(running_cycles + 30 * u64::from(a.rate)),
        max_running_cycles: Some(running_cycles),
        pacing: if a.busy_wait {
            Pacing::BusyWait
        } else {
            Pacing::Sleep
        },
        watchdog_ms: 50,
        auto_enable: false,
        events_to_stderr: true,
    };
    bus_cycle::install_signal_handlers();
    a.rt.apply();
    let loadavg_1m = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()));
    let (cpu0, child0) = clock::cpu_time_ns();
    let wall0 = clock::now_ns();
    let mut child = cmd.spawn()?;
    let stop = AtomicBool::new(false);
    let report = bus_cycle::run_bus(&opts, &mut arm, &stop);
    let status = child.wait()?;
    let wall = clock::now_ns() - wall0;
    let (cpu1, child1) = clock::cpu_time_ns();
    let report = report?;
    anyhow::ensure!(
        report.running_cycles == running_cycles,
        "the controller never enabled the arm or stopped early ({} of {running_cycles} running \
         cycles; controller exit {status})",
        report.running_cycles
    );
    let cpu = (cpu1 - cpu0) + (child1 - child0);
    let f = LoopFigures {
        rate_hz: a.rate,
        cycles: report.running_cycles,
        deadline_misses: report.deadline_misses,
        round_trip_us: Quant4 {
            p50: report.round_trip_us[0],
            p99: report.round_trip_us[1],
            p999: report.round_trip_us[2],
            max: report.round_trip_us[3],
        },
        period_jitter_us: Quant3 {
            p50: report.period_jitter_us[0],
            p99: report.period_jitter_us[1],
            max: report.period_jitter_us[2],
        },
        control_ns: Quant2 {
            p50: report.control_ns[0],
            p99: report.control_ns[1],
        },
        cpu_percent: (cpu as f64 / wall as f64 * 1000.0).round() / 10.0,
        overruns: report.overruns,
        safe_stops: report.safe_stops,
        busy_wait: a.busy_wait,
        rt: a.rt.rt,
        loadavg_1m,
        assembly: a.assembly.clone(),
        controller: a.controller,
        release_build: !cfg!(debug_assertions),
    };
    if a.json {
        println!("{}", serde_json::to_string(&f)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&f)?);
    }
    Ok(ExitCode::SUCCESS)
}
