//! `modrob bus`: the bus-cycle process of one arm (see [`crate::rt::bus_cycle`]).
//!
//! Prints one JSON line per event (`enabled`, `safe-stop`, `controller-dead`, `shutdown`) and a
//! final `{"summary": …}` line on stdout; diagnostics on stderr.

use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, bail};
use sim::plant::PlantConfig;

use crate::rt::arm::{BusSpec, SimPlantArm};
use crate::rt::bus_cycle::{self, BusOptions};
use crate::rt::clock::Pacing;
use crate::rt::realtime::{self, RtSettings};

/// Optional real-time settings, shared by `bus`, `control` and `bench loop`.
#[derive(Debug, Clone, clap::Args)]
pub struct RtArgs {
    /// Try SCHED_FIFO, mlockall and (with --cpu) CPU pinning; each one that is not permitted is
    /// reported and skipped.
    #[arg(long)]
    pub rt: bool,
    /// SCHED_FIFO priority with --rt (1..=99).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: i32,
    /// Pin the real-time thread to this CPU (with --rt).
    #[arg(long)]
    pub cpu: Option<usize>,
}

impl RtArgs {
    /// Applies the settings if `--rt` was given (messages on stderr).
    pub fn apply(&self) {
        if self.rt {
            realtime::apply_and_report(&RtSettings {
                fifo_priority: Some(self.rt_priority),
                lock_memory: true,
                cpu: self.cpu,
            });
        }
    }
}

/// Simulated-plant options.
#[derive(Debug, Clone, clap::Args)]
pub struct PlantArgs {
    /// True friction drawn per joint around the nominal values (factor in [0.7, 1.4)) with this
    /// seed; default: the records' nominal friction.
    #[arg(long)]
    pub plant_seed: Option<u64>,
    /// Gaussian encoder noise σ, rad.
    #[arg(long, default_value_t = 0.0)]
    pub encoder_noise: f64,
}

impl PlantArgs {
    /// The plant configuration for `records`.
    pub fn config(&self, records: &[protocol::record::ModuleRecord]) -> PlantConfig {
        let c = match self.plant_seed {
            Some(s) => PlantConfig::assembly_dependent(records, s),
            None => PlantConfig::nominal(records),
        };
        c.with_encoder_noise(self.encoder_noise)
    }
}

#[derive(Debug, clap::Args)]
pub struct BusArgs {
    /// Arm name: the iceoryx2 services are modrob/<arm>/… ([A-Za-z0-9_-]).
    #[arg(long)]
    pub arm: String,
    /// The arm side: sim-plant:FILE.toml#ASSEMBLY (socketcan:IFACE, socketcand:HOST:PORT later).
    #[arg(long)]
    pub bus: String,
    /// Cycle rate, Hz.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// Consecutive late, stale or absent commands that put the arm into safe stop.
    #[arg(long, default_value_t = 10)]
    pub max_missed: u32,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Spin until each cycle's deadline instead of sleeping.
    #[arg(long)]
    pub busy_wait: bool,
    /// Enable the arm at start without an enable request.
    #[arg(long)]
    pub auto_enable: bool,
    /// Period of the dead-controller check, ms.
    #[arg(long, default_value_t = 10)]
    pub watchdog_ms: u64,
    #[command(flatten)]
    pub plant: PlantArgs,
    #[command(flatten)]
    pub rt: RtArgs,
}

/// Records of a `sim-plant:` spec and the simulated arm.
pub fn sim_arm(
    spec: &BusSpec,
    rate: u32,
    plant: &PlantArgs,
) -> anyhow::Result<(String, Vec<protocol::record::ModuleRecord>, SimPlantArm)> {
    match spec {
        BusSpec::SimPlant { file, assembly } => {
            let records = crate::characterization::load_assembly(file, assembly)
                .with_context(|| format!("loading assembly {assembly} from {}", file.display()))?;
            if rate == 0 {
                bail!("--rate must be > 0 Hz");
            }
            let period = Duration::from_nanos(1_000_000_000 / u64::from(rate));
            let name = format!("{}#{assembly}", file.display());
            let arm = SimPlantArm::new(&name, &records, plant.config(&records), 1, period)?;
            Ok((assembly.clone(), records, arm))
        }
        BusSpec::SocketCan(a) | BusSpec::Socketcand(a) => bail!(
            "--bus {a:?}: the CANopen arm side (SYNC/PDO over host::bus) is not wired into the \
             bus cycle yet; use sim-plant:FILE.toml#ASSEMBLY"
        ),
    }
}

pub fn run(a: BusArgs) -> anyhow::Result<ExitCode> {
    let spec = BusSpec::parse(&a.bus)?;
    let (assembly, records, mut arm) = sim_arm(&spec, a.rate, &a.plant)?;
    let opts = BusOptions {
        arm: a.arm.clone(),
        assembly,
        model_hash: crate::rt::model_hash(&records)?,
        rate_hz: a.rate,
        max_missed: a.max_missed,
        max_cycles: a.duration.map(|d| (d * f64::from(a.rate)).round() as u64),
        max_running_cycles: None,
        pacing: if a.busy_wait {
            Pacing::BusyWait
        } else {
            Pacing::Sleep
        },
        watchdog_ms: a.watchdog_ms,
        auto_enable: a.auto_enable,
        events_to_stderr: false,
    };
    bus_cycle::install_signal_handlers();
    a.rt.apply();
    let stop = AtomicBool::new(false);
    let report = bus_cycle::run_bus(&opts, &mut arm, &stop)?;
    println!("{}", serde_json::json!({ "summary": report }));
    Ok(ExitCode::SUCCESS)
}
