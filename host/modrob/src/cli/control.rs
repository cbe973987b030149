//! `modrob control`: the controller process of one arm (see [`modrob_rt::control_loop`]).
//!
//! Prints a JSON report on stdout at the end (`exit`, `detail`, `commands`, `tracking`,
//! `control_ns`). Exit status 0 when the run ended by duration, bus shutdown or signal; 2 when
//! the bus died or stalled, the arm went to safe stop, or the bus now runs another model; 1 on
//! an error before the loop — among them another controller owning the arm (`arm "lab1" is
//! owned by controller pbafc (pid 12345, since bus cycle 800, 1.6 s ago); stop it first`).
//! With `--in-process` the same controller runs on the simulated plant in this process,
//! without IPC (the reference run).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use crate::cli::bus::{PlantArgs, RtArgs};
use modrob_rt::bus_cycle;
use modrob_rt::control_loop::{self, ControlExit, ControlOptions, ControllerKind, ModelSource};

#[derive(Debug, clap::Args)]
pub struct ControlArgs {
    /// Arm name: the iceoryx2 services are modrob/<arm>/… (not needed with --in-process).
    #[arg(long, required_unless_present = "in_process")]
    pub arm: Option<String>,
    /// Characterization file (TOML) with --assembly; default: the bundled LWA-4P file.
    #[arg(long, requires = "assembly")]
    pub modules: Option<PathBuf>,
    /// Assembly name in that file (must be the one the bus runs). Without it, the model is
    /// built from the records the bus-cycle process publishes (the commissioned arm's own).
    #[arg(long)]
    pub assembly: Option<String>,
    /// Control law.
    #[arg(long, value_enum, default_value_t = ControllerKind::Id)]
    pub controller: ControllerKind,
    /// Stop after this many seconds of running (default: until the bus stops or a signal).
    #[arg(long, value_parser = crate::cli::args::secs())]
    pub duration: Option<f64>,
    /// Spin on the state subscriber instead of sleeping on the wake event.
    #[arg(long)]
    pub busy_wait: bool,
    /// Ask the bus to enable (or re-enable after a safe stop) the arm at start. Every
    /// controller claims the arm first (one owner per arm; refused while another lives).
    #[arg(long)]
    pub enable: bool,
    /// No state for this long → report the bus dead or stalled and stop, ms.
    #[arg(long, default_value_t = 100, value_parser = crate::cli::args::ms(1, 60_000))]
    pub stall_timeout_ms: u64,
    /// How long to wait for the bus-cycle process at start, ms.
    #[arg(long, default_value_t = 5000, value_parser = crate::cli::args::ms(1, 3_600_000))]
    pub connect_timeout_ms: u64,
    /// No IPC: run the same controller on the simulated plant in this process (the reference
    /// for the two-process run) and print its tracking figures.
    #[arg(long)]
    pub in_process: bool,
    /// Cycle rate of the --in-process run, Hz.
    #[arg(long, default_value_t = 1000, value_parser = crate::cli::args::rate_hz::<u32>())]
    pub rate: u32,
    #[command(flatten)]
    pub plant: PlantArgs,
    #[command(flatten)]
    pub rt: RtArgs,
}

pub fn run(a: ControlArgs) -> anyhow::Result<ExitCode> {
    let path = a
        .modules
        .clone()
        .unwrap_or_else(crate::cli::model::default_modules);
    let records = match &a.assembly {
        Some(asm) => Some(
            modrob_records::characterization::load_assembly(&path, asm)
                .with_context(|| format!("loading assembly {asm} from {}", path.display()))?,
        ),
        None => None,
    };
    if a.in_process {
        let (Some(records), Some(assembly)) = (&records, &a.assembly) else {
            anyhow::bail!("--in-process needs --assembly");
        };
        let duration = a.duration.unwrap_or(20.0);
        let summary = modrob_lab::inprocess::track(
            records,
            assembly,
            a.controller,
            a.plant.config(records),
            1,
            a.rate,
            duration,
        )?;
        crate::outln!(
            "{}",
            serde_json::json!({ "exit": "in-process", "tracking": summary })
        );
        return Ok(ExitCode::SUCCESS);
    }
    let opts = ControlOptions {
        arm: a.arm.clone().unwrap_or_default(),
        assembly: a.assembly.clone(),
        enable: a.enable,
        duration_s: a.duration,
        busy_wait: a.busy_wait,
        stall_timeout_ms: a.stall_timeout_ms,
        connect_timeout_ms: a.connect_timeout_ms,
    };
    bus_cycle::install_signal_handlers();
    a.rt.apply();
    let stop = &bus_cycle::SIGNALLED;
    let source = match &records {
        Some(r) => ModelSource::Records(r),
        None => ModelSource::Bus,
    };
    let report = control_loop::run_controller(&opts, source, a.controller, stop)?;
    crate::errln!("control: {}", report.detail);
    crate::outln!("{}", serde_json::to_string(&report)?);
    Ok(match report.exit {
        ControlExit::Duration | ControlExit::BusShutdown | ControlExit::Signal => ExitCode::SUCCESS,
        ControlExit::BusDead
        | ControlExit::Stalled
        | ControlExit::SafeStop
        | ControlExit::ModelChanged => ExitCode::from(2),
    })
}
