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

use sim::assembly::{AssemblyOptions, SimAssembly};

use crate::cli::bus::{CanArgs, PlantArgs, RtArgs, canopen_arm, sim_arm};
use crate::cli::commission::Known;
use modrob_lab::sim_bus::SimBus;
use modrob_rt::arm_side::{ArmSide, BusSpec};
use modrob_rt::bus_cycle::{self, BusOptions};
use modrob_rt::clock::{self, Pacing};
use modrob_rt::control_loop::ControllerKind;

#[derive(Debug, clap::Args)]
pub struct BenchLoopArgs {
    /// Cycle rate, Hz.
    #[arg(long, default_value_t = 1000, value_parser = crate::cli::args::rate_hz::<u32>())]
    pub rate: u32,
    /// Seconds of running cycles to measure.
    #[arg(long, default_value_t = 10.0, value_parser = crate::cli::args::secs())]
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
    /// The arm behind the bus process: the physics plant alone, or the simulated CAN bus
    /// in-process (commissioning, SYNC/PDO with the firmware of every module, plant).
    #[arg(long, value_enum, default_value_t = ArmSideArg::Plant)]
    pub arm_side: ArmSideArg,
    /// First measure the machine alone for the same duration: a bare loop sleeping until the
    /// same absolute deadlines (no IPC, no arm) — wake-up latency and deadlines a loop that
    /// does nothing would already miss (a cyclictest-like baseline of this machine).
    #[arg(long)]
    pub baseline: bool,
    #[command(flatten)]
    pub rt: RtArgs,
}

/// `--arm-side`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ArmSideArg {
    /// `sim-plant:` — the plant, no CAN.
    Plant,
    /// `sim:` — the simulated CAN bus with the firmware in the loop.
    Can,
}

/// The bare-loop baseline (`--baseline`).
#[derive(Debug, Serialize)]
struct Baseline {
    cycles: u64,
    /// Wake-ups later than one period after their deadline (what a loop with zero work
    /// already misses).
    late_by_a_period: u64,
    /// Wake-up latency after the deadline, µs.
    wakeup_latency_us: Quant3,
}

fn baseline(rate: u32, duration: f64, pacing: Pacing) -> Baseline {
    let period = 1_000_000_000 / u64::from(rate.max(1));
    let n = (duration * f64::from(rate)).round() as u64;
    let mut h = modrob_rt::histogram::Histogram::new(100, 1_000_000);
    let mut late = 0;
    let t0 = clock::now_ns() + period;
    for k in 0..n {
        let d = t0 + k * period;
        clock::wait_until(d, pacing);
        let lat = clock::now_ns().saturating_sub(d);
        h.record(lat);
        if lat > period {
            late += 1;
        }
    }
    let us = |v: u64| v as f64 / 1000.0;
    Baseline {
        cycles: n,
        late_by_a_period: late,
        wakeup_latency_us: Quant3 {
            p50: us(h.quantile(0.5)),
            p99: us(h.quantile(0.99)),
            max: us(h.max()),
        },
    }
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
    /// Time the arm side took per cycle, µs (plant step, or SYNC + TPDO collection over the
    /// simulated CAN bus with the firmware of every module).
    arm_us: Quant3,
    /// The bare-loop baseline of this machine (`--baseline`).
    baseline: Option<Baseline>,
    // Context of the figures.
    overruns: u64,
    safe_stops: u64,
    busy_wait: bool,
    rt: bool,
    /// 1-minute load average when the run started (`/proc/loadavg`; this is a shared machine).
    loadavg_1m: Option<f64>,
    assembly: String,
    controller: ControllerKind,
    arm_side: ArmSideArg,
    release_build: bool,
}

pub fn run(a: BenchLoopArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(a.duration > 0.0, "--duration must be > 0 s");
    let modules = a
        .modules
        .clone()
        .unwrap_or_else(crate::cli::model::default_modules);
    let pacing = if a.busy_wait {
        Pacing::BusyWait
    } else {
        Pacing::Sleep
    };
    a.rt.apply();
    let base = a.baseline.then(|| baseline(a.rate, a.duration, pacing));
    let plant = PlantArgs {
        plant_seed: None,
        encoder_noise: 0.0,
        plant: modrob_lab::experiment::PlantModel::Rigid,
    };
    let arm_name = format!("bench-{}", std::process::id());
    // Shared memory first: nothing slow between configuring a CAN arm's drives and its first
    // cycle (`BusService`).
    let service = bus_cycle::BusService::open(&arm_name)?;
    let (assembly, records, mut arm): (String, _, Box<dyn ArmSide>) = match a.arm_side {
        ArmSideArg::Plant => {
            let spec = BusSpec::SimPlant {
                file: modules.clone(),
                assembly: a.assembly.clone(),
            };
            let (asm, rec, arm) = sim_arm(&spec, a.rate, &plant)?;
            (asm, rec, Box::new(arm))
        }
        ArmSideArg::Can => {
            let records = modrob_records::characterization::load_assembly(&modules, &a.assembly)?;
            let asm = SimAssembly::new(
                &records,
                AssemblyOptions {
                    seed: 1,
                    plant: Some(plant.config(&records)?),
                    ..AssemblyOptions::default()
                },
            )?;
            let can = CanArgs {
                assembly: None,
                expect: None,
                known: None,
                collect_us: None,
                consumer_timeout_ms: 50,
                heartbeat_timeout_ms: None,
                max_tpdo_misses: 3,
                // As `modrob bus` runs by default: the bench measures the loop with its probe.
                lss_probe_ms: 200,
                recommission: false,
                script: None,
                command_deadline_ms: 10,
                bitrate: 1_000_000,
                seed: 1,
                bounds: crate::cli::commission::BoundArgs::default(),
            };
            let (rec, arm, event) = canopen_arm(
                SimBus(asm),
                &arm_name,
                &can,
                a.rate,
                true,
                &Known::default(),
            )?;
            crate::errln!("{event}");
            (a.assembly.clone(), rec, Box::new(arm))
        }
    };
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
    .args([
        "--duration",
        &format!(
            "{}",
            (a.duration + 10.0).min(modrob_records::input::MAX_DURATION_S)
        ),
    ])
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
        records: records.clone(),
        rate_hz: a.rate,
        max_missed: u32::MAX,
        max_cycles: Some(running_cycles + 30 * u64::from(a.rate)),
        max_running_cycles: Some(running_cycles),
        pacing,
        watchdog_ms: 50,
        auto_enable: false,
        events_to_stderr: true,
        limit_check: true,
    };
    bus_cycle::install_signal_handlers();
    let loadavg_1m = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()));
    let (cpu0, child0) = clock::cpu_time_ns();
    let wall0 = clock::now_ns();
    let mut child = cmd.spawn()?;
    let stop = AtomicBool::new(false);
    let report = bus_cycle::run_service(&service, &opts, arm.as_mut(), &stop);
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
        arm_us: Quant3 {
            p50: report.arm_us[0],
            p99: report.arm_us[1],
            max: report.arm_us[2],
        },
        baseline: base,
        overruns: report.overruns,
        safe_stops: report.safe_stops,
        busy_wait: a.busy_wait,
        rt: a.rt.rt,
        loadavg_1m,
        assembly: a.assembly.clone(),
        controller: a.controller,
        arm_side: a.arm_side,
        release_build: !cfg!(debug_assertions),
    };
    if a.json {
        println!("{}", serde_json::to_string(&f)?);
    } else {
        println!("{}", serde_json::to_string_pretty(&f)?);
    }
    Ok(ExitCode::SUCCESS)
}
