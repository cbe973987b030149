//! `modrob bus`: the bus-cycle process of one arm (see [`crate::rt::bus_cycle`]).
//!
//! Prints one JSON line per event (`enabled`, `safe-stop`, `controller-dead`, `shutdown`) and a
//! final `{"summary": …}` line on stdout; diagnostics on stderr.
//!
//! `--bus sim-plant:FILE.toml#ASSEMBLY`: the physics plant in-process. `--bus socketcan:IFACE` /
//! `socketcand:HOST:PORT/CHANNEL`: a CANopen arm — connect, commission
//! ([`crate::commission::CommissionOptions::real_bus`]), configure the cyclic torque master
//! ([`crate::cyclic::configure`] with [`crate::cyclic::CyclicOptions::real_bus`] at `--rate`),
//! then the same bus cycle over [`crate::cyclic::rt_arm::CanopenArm`]. The status service
//! carries `--assembly NAME` and the model hash of the *uploaded* records, so `modrob control
//! --assembly NAME` accepts the arm only if its characterization file holds the same records.
//! A `{"commissioned": …}` line (modules, dof, hash, timing) precedes the events and a
//! `{"canopen": …}` line with the cyclic counters follows the summary; on exit the drives are
//! stopped (quick stop, disable, NMT pre-operational).

use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, bail};
use sim::plant::PlantConfig;

use crate::bus::CanBus;
use crate::bus::socketcan::SocketCanBus;
use crate::bus::socketcand::SocketcandBus;
use crate::cyclic::rt_arm::CanopenArm;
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
    /// The arm side: sim-plant:FILE.toml#ASSEMBLY, socketcan:IFACE or
    /// socketcand:HOST:PORT/CHANNEL.
    #[arg(long)]
    pub bus: String,
    /// Assembly name the status service reports for a CAN bus (the controller's --assembly);
    /// required with socketcan:/socketcand:, must match the assembly of sim-plant: if given.
    #[arg(long)]
    pub assembly: Option<String>,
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
        BusSpec::SocketCan(_) | BusSpec::Socketcand { .. } => {
            bail!("--bus: a CAN bus has no simulated plant here; use sim-plant:FILE.toml#ASSEMBLY")
        }
    }
}

pub fn run(a: BusArgs) -> anyhow::Result<ExitCode> {
    let spec = BusSpec::parse(&a.bus)?;
    if a.rate == 0 {
        bail!("--rate must be > 0 Hz");
    }
    match &spec {
        BusSpec::SimPlant { .. } => {
            let (assembly, records, mut arm) = sim_arm(&spec, a.rate, &a.plant)?;
            if let Some(n) = &a.assembly
                && *n != assembly
            {
                bail!("--assembly {n:?} differs from the assembly {assembly:?} of --bus");
            }
            let opts = bus_options(&a, assembly, &records)?;
            run_loop(&a, &opts, &mut arm)
        }
        BusSpec::SocketCan(iface) => {
            let bus = SocketCanBus::open(iface)?;
            run_can(&a, bus, &format!("socketcan:{iface}"))
        }
        BusSpec::Socketcand {
            host,
            port,
            channel,
        } => {
            let bus = SocketcandBus::connect(host, *port, channel)?;
            run_can(&a, bus, &format!("socketcand:{host}:{port}/{channel}"))
        }
    }
}

/// Commissions and configures the CANopen arm on `bus`, runs the bus cycle over it, then stops
/// the drives.
fn run_can<B: CanBus>(a: &BusArgs, mut bus: B, name: &str) -> anyhow::Result<ExitCode> {
    let assembly = a.assembly.clone().with_context(|| {
        format!("--bus {name}: --assembly NAME is required (the name the controller uses)")
    })?;
    let c =
        crate::commission::commission(&mut bus, &crate::commission::CommissionOptions::real_bus())
            .with_context(|| format!("commissioning the modules on {name}"))?;
    let master = crate::cyclic::configure(
        &mut bus,
        &c,
        &crate::cyclic::CyclicOptions::real_bus(f64::from(a.rate)),
    )
    .with_context(|| format!("configuring the cyclic torque master on {name}"))?;
    let opts = bus_options(a, assembly, &c.records)?;
    println!(
        "{}",
        serde_json::json!({ "commissioned": {
            "bus": name,
            "assembly": opts.assembly,
            "modules": c.records.len(),
            "dof": master.dof(),
            "model_hash": format!("{:016x}", opts.model_hash),
            "tpdo": format!("{:?}", master.layout()),
            "bus_load": master.budget().load,
            "commission_wall_ms": c.timing.wall_ms,
            "notes": c.notes,
        }})
    );
    let mut arm = CanopenArm::new(name, bus, master)?;
    let result = run_loop(a, &opts, &mut arm);
    let s = arm.master().stats();
    println!(
        "{}",
        serde_json::json!({ "canopen": {
            "cycles": s.cycles,
            "frames_sent": s.frames_sent,
            "frames_received": s.frames_received,
            "missed_tpdos": s.missed_tpdos,
            "late_tpdos": s.late_tpdos,
            "max_collect_us": s.max_collect_us,
            "overruns": s.overruns,
        }})
    );
    let stopped = arm.shutdown().map(|_| ());
    let code = result?;
    stopped?;
    Ok(code)
}

fn bus_options(
    a: &BusArgs,
    assembly: String,
    records: &[protocol::record::ModuleRecord],
) -> anyhow::Result<BusOptions> {
    Ok(BusOptions {
        arm: a.arm.clone(),
        assembly,
        model_hash: crate::rt::model_hash(records)?,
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
    })
}

fn run_loop(
    a: &BusArgs,
    opts: &BusOptions,
    arm: &mut dyn crate::rt::arm::ArmSide,
) -> anyhow::Result<ExitCode> {
    bus_cycle::install_signal_handlers();
    a.rt.apply();
    let stop = AtomicBool::new(false);
    let report = bus_cycle::run_bus(opts, arm, &stop)?;
    println!("{}", serde_json::json!({ "summary": report }));
    Ok(ExitCode::SUCCESS)
}
