//! `modrob commission --bus ADDR [--json] [--trace FILE] [--seed N] [--watch]`: find the modules,
//! upload their records, synthesize the model (see `modrob_canopen::commission`).

use std::fs::File;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::trace::CandumpWriter;

use modrob_canopen::bus::socketcand::SocketcandBus;
use modrob_canopen::bus::trace::TraceBus;
use modrob_canopen::bus::{BusAddr, CanBus};
use modrob_canopen::commission::report::{CommissionJson, text};
use modrob_canopen::commission::{
    Addressing, CommissionOptions, Commissioned, PhaseTimeouts, StopFlag, WatchOptions, commission,
    watch,
};
use modrob_lab::script::{self, ScriptedAssembly};
use modrob_records::characterization::CharacterizationFile;
use protocol::record::ModuleRecord;
use protocol::wire::lss::LssAddress;

#[derive(Debug, clap::Args)]
pub struct CommissionArgs {
    /// Bus: `sim:FILE.toml#ASSEMBLY` (in-process, virtual time), `socketcan:IFACE`,
    /// `socketcand:HOST:PORT/CHANNEL`.
    #[arg(long)]
    pub bus: String,
    /// Machine-readable output: {"modules","model","timing"}.
    #[arg(long)]
    pub json: bool,
    /// Write the frames to FILE (candump log format): on the simulated bus every frame on the
    /// wire (virtual time), on socketcan/socketcand every frame the host sent or received (host
    /// time, µs since the bus was opened).
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Simulated bus only: seed of the simulation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// After commissioning, watch for modules added, removed or swapped; stop the arm and
    /// re-commission on a change.
    #[arg(long)]
    pub watch: bool,
    /// Stop watching after this many seconds of bus time (default: watch forever).
    #[arg(long, value_parser = crate::cli::args::secs_or_zero())]
    pub watch_for: Option<f64>,
    /// Simulated bus only: physical changes, `SECONDS:off|on:K,…` (K = chain index from 0).
    #[arg(long)]
    pub script: Option<String>,
    /// No chain lines: Fastscan, and node-IDs in this order of serials (base first), e.g. 1001,1002.
    #[arg(long, value_delimiter = ',')]
    pub order: Option<Vec<u32>>,
    /// Number of modules expected (fewer found is an error naming the gap).
    #[arg(long, value_parser = crate::cli::args::modules())]
    pub expect: Option<usize>,
    /// `FILE.toml[#ASSEMBLY]`: modules that may be on the bus; with `#ASSEMBLY`, the order you
    /// built. The master needs no knowledge (chain addressing without an identity scan): what
    /// is found never depends on it; a different arm is reported as a difference.
    #[arg(long)]
    pub known: Option<String>,
    #[command(flatten)]
    pub bounds: BoundArgs,
}

/// Time bounds of commissioning (shared by `commission` and `bus`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BoundArgs {
    /// Total time bound of every commissioning phase, ms (bus clock): reset, addressing (plus as
    /// much again per module addressed), each module's record upload, each module's
    /// configuration, and (`modrob bus`) the drive configuration per joint. Default: the table of
    /// the README's "Every wait ends" (real bus: 2 s per phase and per module).
    #[arg(long, value_parser = crate::cli::args::ms(1, 3_600_000))]
    pub phase_timeout_ms: Option<u64>,
    /// Longest wait of the SDO client for the module's next frame, ms (default: 100 on a real
    /// bus, 5 on the simulated one); a transfer fails after 3 such timeouts.
    #[arg(long, value_parser = crate::cli::args::ms(1, 600_000))]
    pub sdo_timeout_ms: Option<u64>,
    /// How long the master listens for LSS answers after each probe and after the bus fell
    /// quiet, ms (default: 10 on a real bus); the wait for a *configure node-ID* confirmation
    /// becomes at least twice this. Raise it when answers arrive late: a USB adapter with long
    /// latency, or a simulated arm in an emulated guest.
    #[arg(long, value_parser = crate::cli::args::ms(1, 10_000))]
    pub lss_window_ms: Option<u64>,
}

impl BoundArgs {
    /// Puts the bounds into `o`, and the SIGINT/SIGTERM flag as its stop request.
    pub fn apply(&self, o: &mut CommissionOptions) {
        if let Some(ms) = self.phase_timeout_ms {
            o.timeouts = PhaseTimeouts::all(Duration::from_millis(ms));
        }
        if let Some(ms) = self.sdo_timeout_ms {
            o.sdo.timeout = Duration::from_millis(ms);
        }
        if let Some(ms) = self.lss_window_ms {
            o.lss.widen(Duration::from_millis(ms));
        }
        o.stop = Some(StopFlag(&modrob_rt::bus_cycle::SIGNALLED));
    }
}

/// What `--known FILE[#ASSEMBLY]` says (for the report).
#[derive(Clone, Debug, Default)]
pub struct Known {
    /// Every module of the file (LSS address = its identity).
    pub modules: Vec<LssAddress>,
    /// The named assembly, base first, with the module names.
    pub order: Option<(String, Vec<(String, LssAddress)>)>,
}

/// Reads `FILE.toml[#ASSEMBLY]` (see [`CommissionArgs::known`]).
pub fn load_known(spec: &str) -> anyhow::Result<Known> {
    let (file, assembly) = match spec.rsplit_once('#') {
        Some((f, a)) => (f, Some(a)),
        None => (spec, None),
    };
    let path = Path::new(file);
    let f = CharacterizationFile::load(path).context("--known")?;
    let modules = f
        .modules()
        .iter()
        .map(|m| LssAddress::from(m.record.identity))
        .collect();
    let order = match assembly {
        Some(a) => {
            let entry = f.assemblies().iter().find(|e| e.name == a).ok_or_else(|| {
                anyhow::anyhow!(
                    "--known {spec}: no assembly '{a}' in {} (assemblies: {})",
                    path.display(),
                    f.assembly_names().collect::<Vec<_>>().join(", ")
                )
            })?;
            let mut v = Vec::with_capacity(entry.modules.len());
            for name in &entry.modules {
                let rec = f.module(name).ok_or_else(|| {
                    anyhow::anyhow!("--known {spec}: assembly '{a}' names unknown module '{name}'")
                })?;
                v.push((name.clone(), LssAddress::from(rec.identity)));
            }
            Some((a.to_string(), v))
        }
        None => None,
    };
    Ok(Known { modules, order })
}

impl Known {
    /// Puts this knowledge into the addressing options.
    pub fn apply(&self, o: &mut CommissionOptions) {
        o.lss.known = self.modules.clone();
        if let Some((_, v)) = &self.order {
            o.lss.expected = v.iter().map(|(_, a)| *a).collect();
        }
    }

    /// The same modules, and the arm as last commissioned (`records`, base first) as the order
    /// to try first — for a re-commissioning.
    pub fn with_previous(&self, records: &[ModuleRecord]) -> Known {
        let order = records
            .iter()
            .map(|r| (r.name.to_string(), LssAddress::from(r.identity)))
            .collect();
        Known {
            modules: self.modules.clone(),
            order: Some(("as last commissioned".to_string(), order)),
        }
    }

    /// Where the commissioned arm differs from the `#ASSEMBLY` given (empty without one or
    /// when it matches), one line per position.
    pub fn differences(&self, c: &Commissioned) -> Vec<String> {
        let Some((name, v)) = &self.order else {
            return Vec::new();
        };
        let found: Vec<(u8, LssAddress)> = c
            .modules
            .iter()
            .map(|m| {
                let a = [m.vendor_id, m.product_code, m.revision, m.serial];
                (m.node_id, LssAddress::from_parts(a))
            })
            .collect();
        let mut out = Vec::new();
        for k in 0..v.len().max(found.len()) {
            let want = v.get(k);
            let got = found.get(k);
            match (want, got) {
                (Some((n, a)), Some((node, f))) if a != f => out.push(format!(
                    "node {node}: found {} (serial {}), assembly {name} has {n} (serial {}) there",
                    describe(f),
                    f.serial,
                    a.serial
                )),
                (Some((n, a)), None) => out.push(format!(
                    "position {}: assembly {name} has {n} (serial {}), nothing found",
                    k + 1,
                    a.serial
                )),
                (None, Some((node, f))) => out.push(format!(
                    "node {node}: found serial {}, beyond the end of assembly {name}",
                    f.serial
                )),
                _ => {}
            }
        }
        out
    }
}

/// `vendor/product/revision` of an address, hex.
fn describe(a: &LssAddress) -> String {
    format!("{:#x}/{:#x}/{:#x}", a.vendor, a.product, a.revision)
}

fn options(
    args: &CommissionArgs,
    virtual_time: bool,
) -> anyhow::Result<(CommissionOptions, Known)> {
    let mut o = if virtual_time {
        CommissionOptions::virtual_time()
    } else {
        CommissionOptions::real_bus()
    };
    if let Some(order) = &args.order {
        o.addressing = Addressing::Ordered(order.clone());
    }
    o.expected_modules = args.expect;
    args.bounds.apply(&mut o);
    let known = match &args.known {
        Some(k) => load_known(k)?,
        None => Known::default(),
    };
    known.apply(&mut o);
    Ok((o, known))
}

fn print(assembly: &str, c: &Commissioned, json: bool) -> anyhow::Result<()> {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&CommissionJson::new(assembly, c))?
        );
    } else {
        print!("{}", text(c));
    }
    Ok(())
}

fn run_on<B: CanBus + ?Sized>(
    bus: &mut B,
    args: &CommissionArgs,
    (opts, known): &(CommissionOptions, Known),
    assembly: &str,
) -> anyhow::Result<ExitCode> {
    let mut c = commission(bus, opts)?;
    for d in known.differences(&c) {
        let d = format!("differs from --known: {d}");
        if args.json {
            // The JSON object is fixed ({"modules","model","timing"}): on stderr.
            crate::errln!("note: {d}");
        }
        c.notes.push(d);
    }
    print(assembly, &c, args.json)?;
    if args.watch {
        let period = opts.heartbeat_period.unwrap_or(Duration::from_millis(100));
        let w = WatchOptions {
            heartbeat_timeout: period * 3,
            probe_period: period,
            probe_window: opts.lss.window,
            until: match args.watch_for {
                Some(s) => Some(
                    bus.now()
                        + modrob_records::input::duration_from_secs(
                            s,
                            modrob_records::input::MAX_DURATION_S,
                        )
                        .map_err(|e| anyhow::anyhow!("--watch-for: {e}"))?,
                ),
                None => None,
            },
            max_recommissions: usize::MAX,
        };
        let out = watch(bus, opts, &w, &c, &mut |ev| {
            let t = ev.at.as_micros() as f64 / 1e6;
            crate::errln!(
                "watch {t:.3} s: {}; arm stopped, re-commissioning",
                ev.change
            );
            match &ev.result {
                Ok(c) => {
                    let (removed, added) = ev.diff();
                    crate::errln!("  removed serials {removed:?}, added serials {added:?}");
                    let _ = print(assembly, c, args.json);
                }
                Err(e) => crate::errln!("  re-commissioning failed: {e}"),
            }
        });
        match out.bus_error {
            Some(
                e @ (modrob_canopen::bus::BusError::Interrupted
                | modrob_canopen::bus::BusError::Bound { .. }),
            ) => {
                anyhow::bail!("watch: {e}")
            }
            Some(e) => anyhow::bail!("watch: bus failure: {e}"),
            None => {}
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// [`run_on`] over a real bus; with `--trace`, every frame the host sent or received goes to the
/// file as a candump log line stamped with the host's clock.
fn run_traced<B: CanBus>(
    bus: B,
    channel: &str,
    args: &CommissionArgs,
    opts: &(CommissionOptions, Known),
    assembly: &str,
) -> anyhow::Result<ExitCode> {
    let Some(path) = &args.trace else {
        let mut bus = bus;
        return run_on(&mut bus, args, opts, assembly);
    };
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = CandumpWriter::new(BufWriter::new(file), channel);
    let mut failed: Option<std::io::Error> = None;
    let r = {
        let mut traced = TraceBus::new(bus, |t, _, f: &protocol::wire::CanFrame| {
            if failed.is_none()
                && let Err(e) = w.write(t, f)
            {
                failed = Some(e);
            }
        });
        run_on(&mut traced, args, opts, assembly)
    };
    if let Some(e) = failed {
        return Err(e).with_context(|| format!("writing {}", path.display()));
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    r
}

pub fn run(args: CommissionArgs) -> anyhow::Result<ExitCode> {
    // SIGINT/SIGTERM end every wait within `commission::blocking::STOP_SLICE` (commissioning and
    // the watch), with an error naming the phase.
    modrob_rt::bus_cycle::install_signal_handlers();
    let addr: BusAddr = args
        .bus
        .parse()
        .with_context(|| format!("--bus {}", args.bus))?;
    if !matches!(addr, BusAddr::Sim { .. }) && args.script.is_some() {
        anyhow::bail!("--script needs the simulated bus (--bus sim:FILE.toml#ASSEMBLY)");
    }
    match &addr {
        BusAddr::Sim { file, assembly } => {
            let opts = options(&args, true)?;
            let records = modrob_records::characterization::load_assembly(file, assembly)?;
            let asm = SimAssembly::new(
                &records,
                AssemblyOptions {
                    seed: args.seed,
                    ..AssemblyOptions::default()
                },
            )
            .with_context(|| format!("building simulated assembly {assembly}"))?;
            let steps = match &args.script {
                Some(s) => script::parse(s, records.len()).map_err(anyhow::Error::msg)?,
                None => Vec::new(),
            };
            let mut bus = ScriptedAssembly::new(asm, steps);
            if args.trace.is_some() {
                bus.asm.client().world().bus().borrow_mut().enable_trace();
            }
            let r = run_on(&mut bus, &args, &opts, assembly);
            if let Some(path) = &args.trace {
                let file =
                    File::create(path).with_context(|| format!("creating {}", path.display()))?;
                let mut w = CandumpWriter::new(BufWriter::new(file), "can0");
                for f in bus.asm.client().world().bus().borrow_mut().take_trace() {
                    w.write(f.time, &f.frame)
                        .with_context(|| format!("writing {}", path.display()))?;
                }
                w.flush()
                    .with_context(|| format!("writing {}", path.display()))?;
                let mut inner = w.into_inner();
                inner.flush().ok();
            }
            r
        }
        BusAddr::SocketCan { iface } => {
            let opts = options(&args, false)?;
            // The echo of our frames: the pump counts its windows from it.
            let bus = modrob_canopen::bus::socketcan::SocketCanBus::open_with(
                iface,
                &modrob_canopen::bus::socketcan::SocketCanOptions {
                    echo: true,
                    ..Default::default()
                },
            )?;
            run_traced(bus, iface, &args, &opts, iface)
        }
        BusAddr::Socketcand {
            host,
            port,
            channel,
        } => {
            let opts = options(&args, false)?;
            let bus = SocketcandBus::connect(host, *port, channel)?;
            run_traced(bus, channel, &args, &opts, channel)
        }
    }
}
