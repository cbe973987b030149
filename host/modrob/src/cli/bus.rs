//! `modrob bus`: the bus-cycle process of one arm (see [`modrob_rt::bus_cycle`]).
//!
//! Prints one JSON line per event (`commissioned` on a CAN bus, `owner`, `enabled`,
//! `safe-stop`, `controller-dead`, `owner-released`, `request-refused`, `foreign-command`,
//! `shutdown`) and a final `{"summary": …}` line on stdout (`foreign_commands`,
//! `refused_requests` among its counters; with a `"can"` object of the cyclic master's counters
//! on a CAN bus); diagnostics on stderr.
//!
//! On a CAN bus (`sim:`, `socketcan:`, `socketcand:`) the process first commissions the arm
//! (`modrob_canopen::commission`), configures the cyclic exchange (`modrob_canopen::cyclic::configure`: PDO
//! mappings, CST mode, host heartbeat, drives enabled) and publishes the uploaded records on
//! the model service; at the end it brings the arm to rest (`CyclicMaster::stop`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, bail};
use modrob_lab::experiment::{ElasticKnobs, PlantModel};
use sim::plant::PlantConfig;

use protocol::record::ModuleRecord;
use sim::assembly::{AssemblyOptions, SimAssembly};

use crate::cli::commission::{BoundArgs, Known, load_known};
use modrob_canopen::bus::{BusAddr, CanBus};
use modrob_canopen::commission::{CommissionOptions, commission};
use modrob_canopen::cyclic::{CyclicOptions, configure};
use modrob_lab::plant_arm::SimPlantArm;
use modrob_rt::arm_side::BusSpec;
use modrob_rt::bus_cycle::{self, BusOptions};
use modrob_rt::canopen_arm::{CanopenArm, MasterPacing};
use modrob_rt::clock::Pacing;
use modrob_rt::realtime::{self, RtSettings};

/// Optional real-time settings, shared by `bus`, `control` and `bench loop`.
#[derive(Debug, Clone, clap::Args)]
pub struct RtArgs {
    /// Try SCHED_FIFO, mlockall and (with --cpu) CPU pinning; each one that is not permitted is
    /// reported and skipped.
    #[arg(long)]
    pub rt: bool,
    /// SCHED_FIFO priority with --rt (1..=99).
    #[arg(long, default_value_t = 50, value_parser = crate::cli::args::int::<i32>(1, 99, "PRIO", ""))]
    pub rt_priority: i32,
    /// Pin the real-time thread to this CPU (with --rt).
    #[arg(long, value_parser = crate::cli::args::int::<usize>(0, 4095, "CPU", ""))]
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
    #[arg(long, default_value_t = 0.0, value_parser = crate::cli::args::real(0.0, false, 1.0, "SIGMA", "rad"))]
    pub encoder_noise: f64,
    /// Plant physics: rigid (the default) or elastic (harmonic-drive joints: catalogue
    /// stiffness, motor-side friction and encoder, 500 Hz torque loop; README "Elastic plant").
    #[arg(long, value_enum, default_value_t = PlantModel::Rigid)]
    pub plant: PlantModel,
}

impl PlantArgs {
    /// The plant configuration for `records` (the elastic plant's per-joint draws from
    /// `--plant-seed`, 0 without).
    pub fn config(
        &self,
        records: &[protocol::record::ModuleRecord],
    ) -> anyhow::Result<PlantConfig> {
        let c = match self.plant_seed {
            Some(s) => PlantConfig::assembly_dependent(records, s),
            None => PlantConfig::nominal(records),
        };
        let c = c.with_encoder_noise(self.encoder_noise);
        Ok(self.plant.apply(
            c,
            records,
            self.plant_seed.unwrap_or(0),
            ElasticKnobs::default(),
        )?)
    }
}

#[derive(Debug, clap::Args)]
pub struct BusArgs {
    /// The arm's configuration file (TOML, `modrob config example`): its keys stand for flags
    /// of this command; a flag given here wins over the file.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Arm name: the iceoryx2 services are modrob/<arm>/… ([A-Za-z0-9_-]).
    #[arg(long)]
    pub arm: String,
    /// The arm side: sim-plant:FILE.toml#ASSEMBLY (the plant alone, no CAN),
    /// sim:FILE.toml#ASSEMBLY (the simulated CAN bus in-process: firmware of every module +
    /// plant), socketcan:IFACE, or socketcand:HOST:PORT/CHANNEL (e.g. `modrob sim --socketcand`).
    /// On a CAN bus the arm is commissioned first and driven over SYNC/PDO.
    #[arg(long)]
    pub bus: String,
    /// Cycle rate, Hz.
    #[arg(long, default_value_t = 1000, value_parser = crate::cli::args::rate_hz::<u32>())]
    pub rate: u32,
    /// Consecutive late, stale or absent commands that put the arm into safe stop.
    #[arg(long, default_value_t = 10, value_parser = crate::cli::args::int::<u32>(1, 10_000_000, "N", "cycles"))]
    pub max_missed: u32,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_parser = crate::cli::args::secs())]
    pub duration: Option<f64>,
    /// Spin until each cycle's deadline instead of sleeping.
    #[arg(long)]
    pub busy_wait: bool,
    /// Enable the arm at start without an enable request (commands are still taken only from
    /// the controller that claims the arm: until one does, the arm counts them absent).
    #[arg(long)]
    pub auto_enable: bool,
    /// Period of the dead-controller and owner check, ms (a competing claim triggers a check
    /// at once).
    #[arg(long, default_value_t = 10, value_parser = crate::cli::args::ms(1, 3_600_000))]
    pub watchdog_ms: u64,
    /// Do not check the joints against the records' position and velocity limits (by default a
    /// joint beyond one safe-stops the arm). For showing that the module firmware alone still
    /// stops the arm (CiA 402 fault, EMCY 0x8612 / 0x8400); never for operation.
    #[arg(long)]
    pub no_limit_check: bool,
    /// Serve a live Foxglove view of the arm on this address (e.g. 127.0.0.1:8765; port 0
    /// picks one): joint states, torques, URDF, module table (README "Python API and Foxglove").
    #[arg(long, value_name = "ADDR:PORT")]
    pub foxglove: Option<std::net::SocketAddr>,
    /// Record the run as a ROS 2 bag in MCAP, from a writer thread off the cycle (README
    /// "ROS 2 and MCAP").
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    #[command(flatten)]
    pub can: CanArgs,
    #[command(flatten)]
    pub plant: PlantArgs,
    #[command(flatten)]
    pub rt: RtArgs,
}

/// Options of the CANopen arm side (`sim:`, `socketcan:`, `socketcand:`).
#[derive(Debug, Clone, clap::Args)]
pub struct CanArgs {
    /// Assembly name the status service reports for a commissioned CAN arm (a controller
    /// started with --assembly must name the same); default: the assembly of a sim: address,
    /// else "commissioned".
    #[arg(long)]
    pub assembly: Option<String>,
    /// Modules expected on the bus (commissioning refuses another count).
    #[arg(long, value_parser = crate::cli::args::modules())]
    pub expect: Option<usize>,
    /// `FILE.toml[#ASSEMBLY]`: modules that may be on the bus, tried first while addressing
    /// (as `modrob commission --known`).
    #[arg(long)]
    pub known: Option<String>,
    /// TPDO collection window after SYNC on a wall-clock bus, µs (default: ¾ of the period).
    /// TPDOs arriving later count as late and mark the joint stale for that cycle.
    #[arg(long, value_parser = crate::cli::args::int::<u64>(1, 1_000_000, "US", "us"))]
    pub collect_us: Option<u64>,
    /// Host heartbeat consumer time written to every joint (0x1016:1), ms: a module that misses
    /// the host heartbeat this long stops its drive.
    #[arg(long, default_value_t = 50, value_parser = crate::cli::args::ms(1, 65_535))]
    pub consumer_timeout_ms: u64,
    /// A module whose heartbeat is silent this long stops the arm, ms (default: three
    /// heartbeat producer periods as commissioning set them).
    #[arg(long, value_parser = crate::cli::args::ms(1, 65_535))]
    pub heartbeat_timeout_ms: Option<u64>,
    /// Period of the LSS probe for modules plugged in while the arm runs, ms (0: off): an
    /// *identify non-configured remote slave* (CiA 305 cs 0x4C, one 8-byte frame, sent right
    /// after a cycle's TPDOs, counted in the bus budget). A module plugged in boots without
    /// node-ID and is otherwise silent; its answer stops the arm like a lost heartbeat
    /// (`--recommission`: re-commissioned).
    #[arg(long, default_value_t = 200, value_parser = crate::cli::args::ms(0, 60_000))]
    pub lss_probe_ms: u64,
    /// A joint may miss this many TPDOs in a row; one more stops the arm (the module is gone or
    /// the bus broke).
    #[arg(long, default_value_t = 3, value_parser = crate::cli::args::int::<u32>(0, 10_000, "N", "TPDOs"))]
    pub max_tpdo_misses: u32,
    /// Torque command deadline of the simulated modules' firmware (sim: only), ms.
    #[arg(long, default_value_t = 10, value_parser = crate::cli::args::ms(1, 60_000))]
    pub command_deadline_ms: u64,
    /// Bit rate of the CAN bus, bit/s: the cyclic exchange's bus-load budget (PDO layout
    /// choice, refusal of a rate the bus cannot carry) is computed for it.
    #[arg(long, default_value_t = 1_000_000, value_parser = crate::cli::args::int::<u32>(10_000, 1_000_000, "BIT/S", "bit/s"))]
    pub bitrate: u32,
    /// Seed of the simulated bus (sim: only).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// When the arm changes while running (a module reset, gone, added — the bus cycle's watch
    /// stops the arm naming it), bring it to rest and commission it again
    /// instead of exiting: the new model is published on the model service, a running
    /// controller stops (`model-changed` / `bus-shutdown`), a new one takes the new model and
    /// must enable the arm again.
    #[arg(long)]
    pub recommission: bool,
    /// Scripted physical changes of the simulated arm (sim: only), `SECONDS:off:K` /
    /// `SECONDS:on:K` comma-separated (K = chain index from 0), virtual time.
    #[arg(long)]
    pub script: Option<String>,
    #[command(flatten)]
    pub bounds: BoundArgs,
}

/// Records of a `sim-plant:` spec and the simulated arm.
pub fn sim_arm(
    spec: &BusSpec,
    rate: u32,
    plant: &PlantArgs,
) -> anyhow::Result<(String, Vec<protocol::record::ModuleRecord>, SimPlantArm)> {
    match spec {
        BusSpec::SimPlant { file, assembly } => {
            let records = modrob_records::characterization::load_assembly(file, assembly)
                .with_context(|| format!("loading assembly {assembly} from {}", file.display()))?;
            if rate == 0 {
                bail!("--rate must be > 0 Hz");
            }
            let period = Duration::from_nanos(1_000_000_000 / u64::from(rate));
            let name = format!("{}#{assembly}", file.display());
            let arm = SimPlantArm::new(&name, &records, plant.config(&records)?, 1, period)?;
            Ok((assembly.clone(), records, arm))
        }
        BusSpec::Can(a) => bail!("--bus {a:?} is a CAN bus, not a sim-plant: arm"),
    }
}

fn bus_options(
    a: &BusArgs,
    assembly: String,
    records: Vec<ModuleRecord>,
) -> anyhow::Result<BusOptions> {
    Ok(BusOptions {
        arm: a.arm.clone(),
        assembly,
        records,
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
        limit_check: !a.no_limit_check,
    })
}

/// A commissioned, configured CANopen arm on `bus`, ready for [`bus_cycle::run_bus`]
/// (module docs of [`modrob_rt::canopen_arm`]), with the uploaded records and the
/// `commissioned` event line (JSON) to print.
pub fn canopen_arm<B: CanBus>(
    mut bus: B,
    arm: &str,
    can: &CanArgs,
    rate: u32,
    virtual_time: bool,
    known: &Known,
) -> anyhow::Result<(Vec<ModuleRecord>, CanopenArm<B>, serde_json::Value)> {
    let (records, master, pacing, event) = prepare(&mut bus, arm, can, rate, virtual_time, known)?;
    let arm = CanopenArm::new(arm, bus, master, pacing)?;
    Ok((records, arm, event))
}

/// Commissioning + cyclic configuration of [`canopen_arm`], on a borrowed bus (a failed attempt
/// leaves the bus to the caller for the next one), with what the host knows of the modules
/// (`--known`, or the arm as last commissioned: [`Known::with_previous`]).
fn prepare<B: CanBus>(
    bus: &mut B,
    arm: &str,
    can: &CanArgs,
    rate: u32,
    virtual_time: bool,
    known: &Known,
) -> anyhow::Result<(
    Vec<ModuleRecord>,
    modrob_canopen::cyclic::CyclicMaster,
    MasterPacing,
    serde_json::Value,
)> {
    if rate == 0 {
        bail!("--rate must be > 0 Hz");
    }
    let mut copts = if virtual_time {
        CommissionOptions::virtual_time()
    } else {
        CommissionOptions::real_bus()
    };
    copts.expected_modules = can.expect;
    known.apply(&mut copts);
    can.bounds.apply(&mut copts);
    let c = commission(bus, &copts).context("commissioning")?;
    let mut yopts = if virtual_time {
        CyclicOptions::virtual_time(f64::from(rate))
    } else {
        CyclicOptions::real_bus(f64::from(rate))
    };
    yopts.consumer_timeout = protocol::time::Duration::from_millis(can.consumer_timeout_ms);
    yopts.bitrate = can.bitrate;
    yopts.max_consecutive_misses = can.max_tpdo_misses;
    yopts.lss_probe_period =
        (can.lss_probe_ms > 0).then(|| protocol::time::Duration::from_millis(can.lss_probe_ms));
    yopts.stop = copts.stop;
    if let Some(ms) = can.bounds.phase_timeout_ms {
        yopts.configure_per_joint = protocol::time::Duration::from_millis(ms);
    }
    if let Some(ms) = can.bounds.sdo_timeout_ms {
        yopts.sdo.timeout = protocol::time::Duration::from_millis(ms);
    }
    let mut master = configure(bus, &c, &yopts).context("configuring the cyclic exchange")?;
    let producer = copts
        .heartbeat_period
        .unwrap_or(protocol::time::Duration::from_millis(100));
    let hb_timeout = can
        .heartbeat_timeout_ms
        .map_or(producer * 3, protocol::time::Duration::from_millis);
    let watched: Vec<(u8, u32)> = c.modules.iter().map(|m| (m.node_id, m.serial)).collect();
    master.watch_heartbeats(&watched, hb_timeout, bus.now());
    let period_us = 1_000_000 / u64::from(rate);
    let pacing = if virtual_time {
        MasterPacing::OwnGrid
    } else {
        MasterPacing::Caller {
            collect: protocol::time::Duration::from_micros(
                can.collect_us.unwrap_or(period_us * 3 / 4),
            ),
        }
    };
    let serials: Vec<u32> = c.modules.iter().map(|m| m.serial).collect();
    let event = serde_json::json!({
            "arm": arm,
            "event": "commissioned",
            "modules": c.modules.len(),
            "joints": master.dof(),
            "serials": serials,
            "bus_ms": c.timing.bus_ms,
            "tpdo": format!("{:?}", master.layout()),
    });
    Ok((c.records, master, pacing, event))
}

/// Most re-commissionings of one `--recommission` process, and commissioning attempts per
/// re-commissioning (an arm being re-plugged may be caught half-assembled).
const MAX_RECOMMISSIONS: u32 = 16;
const MAX_ATTEMPTS: u32 = 20;

fn run_can<B: CanBus>(
    a: &BusArgs,
    bus: B,
    default_assembly: &str,
    virtual_time: bool,
) -> anyhow::Result<ExitCode> {
    // Shared memory first: nothing slow between configuring the drives and the first cycle.
    let service = bus_cycle::BusService::open(&a.arm)?;
    bus_cycle::install_signal_handlers();
    let assembly = a
        .can
        .assembly
        .clone()
        .unwrap_or_else(|| default_assembly.to_string());
    let stop = AtomicBool::new(false);
    let total = a.duration.map(|d| (d * f64::from(a.rate)).round() as u64);
    let mut done_cycles = 0u64;
    let mut bus = Some(bus);
    let mut recommissions = 0u32;
    let known = match &a.can.known {
        Some(k) => load_known(k)?,
        None => Known::default(),
    };
    // The records of the arm as last commissioned (their addresses guide a re-commissioning).
    let mut previous: Vec<ModuleRecord> = Vec::new();
    loop {
        let Some(b) = bus.take() else {
            bail!("internal: no bus to commission on");
        };
        let (records, mut arm) = if recommissions == 0 {
            let (r, arm, event) = canopen_arm(b, &a.arm, &a.can, a.rate, virtual_time, &known)?;
            crate::outln!("{event}");
            (r, arm)
        } else {
            recommission(a, b, virtual_time, &known.with_previous(&previous))?
        };
        previous.clone_from(&records);
        let mut opts = bus_options(a, assembly.clone(), records)?;
        opts.max_cycles = total.map(|t| t.saturating_sub(done_cycles).max(1));
        a.rt.apply();
        let report = bus_cycle::run_service(&service, &opts, &mut arm, &stop);
        let stats = arm.master().stats();
        let changed = report.as_ref().err().is_some_and(|e| {
            e.chain().any(|c| {
                c.downcast_ref::<modrob_canopen::cyclic::CyclicError>()
                    .is_some()
            })
        });
        if a.can.recommission && changed && recommissions < MAX_RECOMMISSIONS {
            let e = report.err().map(|e| format!("{e:#}")).unwrap_or_default();
            done_cycles += stats.cycles;
            let (b, stopped) = arm.release();
            crate::outln!(
                "{}",
                serde_json::json!({
                    "arm": a.arm,
                    "event": "re-commissioning",
                    "cause": e,
                    "stopped": stopped.as_ref().map(|_| "ok".to_string()).unwrap_or_else(|e| format!("{e:#}")),
                })
            );
            recommissions += 1;
            bus = Some(b);
            continue;
        }
        let shutdown = arm.shutdown();
        let report = report?;
        shutdown?;
        crate::outln!(
            "{}",
            serde_json::json!({ "summary": report, "recommissions": recommissions, "can": {
                "cycles": stats.cycles,
                "missed_tpdos": stats.missed_tpdos,
                "late_tpdos": stats.late_tpdos,
                "max_collect_us": stats.max_collect_us,
                "frames_sent": stats.frames_sent,
                "frames_received": stats.frames_received,
            }})
        );
        return Ok(ExitCode::SUCCESS);
    }
}

/// Commissions the changed arm again (bounded attempts, 0.5 s apart on the bus clock: the arm
/// may be caught while modules are still being plugged), printing one `commissioned` line.
fn recommission<B: CanBus>(
    a: &BusArgs,
    mut bus: B,
    virtual_time: bool,
    known: &Known,
) -> anyhow::Result<(Vec<ModuleRecord>, CanopenArm<B>)> {
    let mut last = None;
    for attempt in 1..=MAX_ATTEMPTS {
        // Let the arm settle: frames of the old configuration drain, new modules boot (at most
        // 4096 frames: a flood does not hold it; a signal ends it within one slice).
        let until = bus.now() + protocol::time::Duration::from_millis(500);
        let mut link = modrob_canopen::commission::BlockingBus::new(&mut bus);
        link.set_stop(Some(modrob_canopen::commission::StopFlag(
            &bus_cycle::SIGNALLED,
        )));
        for _ in 0..4096 {
            match link.recv(until) {
                Ok(Some(_)) => {}
                Ok(None) => break,
                Err(e) => bail!("re-commissioning: {e}"),
            }
        }
        match prepare(&mut bus, &a.arm, &a.can, a.rate, virtual_time, known) {
            Ok((records, master, pacing, event)) => {
                crate::outln!("{event}");
                let arm = CanopenArm::new(&a.arm, bus, master, pacing)?;
                return Ok((records, arm));
            }
            Err(e) => {
                if bus_cycle::SIGNALLED.load(std::sync::atomic::Ordering::Relaxed) {
                    return Err(e.context("re-commissioning"));
                }
                crate::errln!("bus: re-commissioning attempt {attempt} of {MAX_ATTEMPTS}: {e:#}");
                last = Some(e);
            }
        }
    }
    Err(last
        .map(|e| e.context("re-commissioning"))
        .unwrap_or_else(|| anyhow::anyhow!("re-commissioning failed")))
}

pub fn run(a: BusArgs) -> anyhow::Result<ExitCode> {
    let Some(path) = a.record.clone() else {
        return run_bus_process(a);
    };
    let rec = crate::cli::ros2::recorder::Recorder::start(&a.arm, &path)?;
    let r = run_bus_process(a);
    let stats = rec.finish()?;
    crate::errln!(
        "bus: recorded {} ({} messages, {} joint states, {} states not seen, {} bytes)",
        stats.path.display(),
        stats.messages,
        stats.joint_states,
        stats.dropped_states,
        stats.bytes
    );
    crate::outln!(
        "{}",
        serde_json::json!({ "event": "recorded", "record": stats })
    );
    r
}

fn run_bus_process(a: BusArgs) -> anyhow::Result<ExitCode> {
    let spec = BusSpec::parse(&a.bus)?;
    // The live view: its own thread and iceoryx2 node, stopped when `run` returns.
    let _view = match a.foxglove {
        Some(addr) => {
            modrob_rt::services::validate_arm_name(&a.arm)?;
            let view = crate::foxglove::FoxgloveBridge::start(&a.arm, addr)?;
            let listen = std::net::SocketAddr::new(addr.ip(), view.port());
            crate::outln!(
                "{}",
                serde_json::json!({"arm": a.arm, "event": "foxglove", "listen": listen.to_string()})
            );
            Some(view)
        }
        None => None,
    };
    if a.can.script.is_some() && !matches!(spec, BusSpec::Can(BusAddr::Sim { .. })) {
        bail!("--script needs the simulated CAN bus (--bus sim:FILE.toml#ASSEMBLY)");
    }
    if a.can.recommission && matches!(spec, BusSpec::SimPlant { .. }) {
        bail!("--recommission needs a CAN bus (sim:, socketcan:, socketcand:), not sim-plant:");
    }
    match &spec {
        BusSpec::SimPlant { .. } => {}
        BusSpec::Can(BusAddr::Sim { file, assembly }) => {
            if a.can.command_deadline_ms == 0 {
                bail!("--command-deadline-ms must be > 0");
            }
            let records = modrob_records::characterization::load_assembly(file, assembly)
                .with_context(|| format!("loading assembly {assembly} from {}", file.display()))?;
            let asm = SimAssembly::new(
                &records,
                AssemblyOptions {
                    seed: a.can.seed,
                    plant: Some(a.plant.config(&records)?),
                    command_deadline: protocol::time::Duration::from_millis(
                        a.can.command_deadline_ms,
                    ),
                    ..AssemblyOptions::default()
                },
            )
            .with_context(|| format!("building simulated assembly {assembly}"))?;
            let steps = match &a.can.script {
                Some(s) => modrob_lab::script::parse(s, records.len())
                    .map_err(|e| anyhow::anyhow!("--script: {e}"))?,
                None => Vec::new(),
            };
            let bus = modrob_lab::script::ScriptedAssembly::new(asm, steps);
            return run_can(&a, bus, assembly, true);
        }
        BusSpec::Can(BusAddr::SocketCan { iface }) => {
            let bus = modrob_canopen::bus::socketcan::SocketCanBus::open(iface)?;
            return run_can(&a, bus, "commissioned", false);
        }
        BusSpec::Can(BusAddr::Socketcand {
            host,
            port,
            channel,
        }) => {
            let bus =
                modrob_canopen::bus::socketcand::SocketcandBus::connect(host, *port, channel)?;
            return run_can(&a, bus, "commissioned", false);
        }
    }
    let (assembly, records, mut arm) = sim_arm(&spec, a.rate, &a.plant)?;
    let opts = bus_options(&a, assembly, records)?;
    bus_cycle::install_signal_handlers();
    a.rt.apply();
    let stop = AtomicBool::new(false);
    let report = bus_cycle::run_bus(&opts, &mut arm, &stop)?;
    crate::outln!("{}", serde_json::json!({ "summary": report }));
    Ok(ExitCode::SUCCESS)
}
