//! `modrob record read|write|backup|restore --bus ADDR`: module records over the bus, through
//! `modrob_canopen::records` (scan, upload and decode, the characterization write with staged
//! download, save, read-back and lock). Files are characterization files (TOML), the format
//! `modrob record check` reads.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use protocol::cob::NodeId;
use protocol::record::{ModuleRecord, printable};
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, NodeIds, SimAssembly};

use modrob_canopen::bus::socketcan::SocketCanBus;
use modrob_canopen::bus::socketcand::SocketcandBus;
use modrob_canopen::bus::{BusAddr, CanBus};
use modrob_canopen::records::{
    Answer, ReadRecord, RecordOptions, WriteReport, identity, read_record, scan, write_record,
};
use modrob_lab::power_cut::{Cut, PowerCutBus};
use modrob_lab::sim_bus::SimBus;
use modrob_records::characterization::{CharacterizationFile, records_to_toml};

/// The bus and its settings, shared by the four subcommands.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// Bus: `socketcan:IFACE`, `socketcand:HOST:PORT/CHANNEL`, or `sim:FILE.toml#ASSEMBLY` (the
    /// simulated arm in this process, node-IDs 1, 2, … in chain order as after commissioning;
    /// what is written there ends with the process).
    #[arg(long)]
    pub bus: String,
    /// Longest wait of the SDO client for the module's next frame, ms (3 tries per transfer;
    /// default 300 on a real bus, 20 on the simulated one).
    #[arg(long, value_parser = crate::cli::args::ms(1, 600_000))]
    pub sdo_timeout_ms: Option<u64>,
    /// Simulated bus only: seed of the simulation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `modrob record read`.
#[derive(Debug, clap::Args)]
pub struct ReadArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// Node-ID of the module (1..=127); default: every module that answers.
    #[arg(long, value_parser = crate::cli::args::int::<u8>(1, 127, "N", ""))]
    pub node: Option<u8>,
    /// Write the characterization file here instead of stdout.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

/// `modrob record write`.
#[derive(Debug, clap::Args)]
pub struct WriteArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// Node-ID of the module (1..=127).
    #[arg(long, value_parser = crate::cli::args::int::<u8>(1, 127, "N", ""))]
    pub node: u8,
    /// `FILE.toml#MODULE`: the module of a characterization file to write.
    pub record: String,
    /// Write the record even though its identity (vendor, product, revision, serial) differs
    /// from the module's 0x1018 (the module takes the new identity at its next reset).
    #[arg(long)]
    pub force_identity: bool,
    /// Simulated bus only: cut the module's power during the write — `request:K` (before the
    /// K-th SDO request to it), `save` (after the download, before the save), `commit:OPS`
    /// (after OPS flash operations of the commit); then report what it serves after power-up.
    #[arg(long, hide = true)]
    pub sim_cut: Option<Cut>,
}

/// `modrob record backup`.
#[derive(Debug, clap::Args)]
pub struct BackupArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// Directory for the files, one per module: `serial-SERIAL.toml` (created if missing).
    pub dir: PathBuf,
}

/// `modrob record restore`.
#[derive(Debug, clap::Args)]
pub struct RestoreArgs {
    #[command(flatten)]
    pub bus: BusArgs,
    /// Directory of `modrob record backup` (every `*.toml` in it is read).
    pub dir: PathBuf,
    /// Write records whose vendor, product or revision differ from the module's 0x1018.
    #[arg(long)]
    pub force_identity: bool,
}

/// An opened bus.
enum Opened {
    Sim(Box<SimAssembly>),
    SocketCan(SocketCanBus),
    Socketcand(SocketcandBus),
}

impl Opened {
    fn with<R>(&mut self, f: impl FnOnce(&mut dyn CanBus) -> R) -> R {
        match self {
            Opened::Sim(a) => f(&mut SimBus(&mut **a)),
            Opened::SocketCan(b) => f(b),
            Opened::Socketcand(b) => f(b),
        }
    }
}

fn open(a: &BusArgs) -> anyhow::Result<(Opened, RecordOptions)> {
    let addr: BusAddr = a.bus.parse().with_context(|| format!("--bus {}", a.bus))?;
    let (bus, mut opts) = match &addr {
        BusAddr::Sim { file, assembly } => {
            let records = modrob_records::characterization::load_assembly(file, assembly)?;
            let mut asm = SimAssembly::new(
                &records,
                AssemblyOptions {
                    seed: a.seed,
                    node_ids: NodeIds::Stored,
                    ..AssemblyOptions::default()
                },
            )
            .with_context(|| format!("building simulated assembly {assembly}"))?;
            // Let the modules boot.
            let t = asm.now() + Duration::from_millis(20);
            asm.client().advance_until(t);
            (Opened::Sim(Box::new(asm)), RecordOptions::virtual_time())
        }
        BusAddr::SocketCan { iface } => (
            Opened::SocketCan(SocketCanBus::open(iface)?),
            RecordOptions::real_bus(),
        ),
        BusAddr::Socketcand {
            host,
            port,
            channel,
        } => (
            Opened::Socketcand(SocketcandBus::connect(host, *port, channel)?),
            RecordOptions::real_bus(),
        ),
    };
    if let Some(ms) = a.sdo_timeout_ms {
        opts.sdo.timeout = Duration::from_millis(ms);
    }
    Ok((bus, opts))
}

fn node_id(n: u8) -> anyhow::Result<NodeId> {
    NodeId::new(n).with_context(|| format!("--node {n}"))
}

/// The modules that answer, or an error saying how to give them node-IDs.
fn answering(
    bus: &mut dyn CanBus,
    opts: &RecordOptions,
    addr: &str,
) -> anyhow::Result<Vec<Answer>> {
    let found = scan(bus, opts).with_context(|| format!("scanning {addr}"))?;
    if found.is_empty() {
        anyhow::bail!(
            "{addr}: no module answered at node-IDs 1..=127 (0x1018:4): commission the bus first (modrob commission --bus {addr}), or start the simulator with --node-ids stored"
        );
    }
    Ok(found)
}

/// Header of a file written from the bus.
fn header(addr: &str, reads: &[&ReadRecord]) -> String {
    let mut h = format!(
        "Module records read from the bus ({addr}) by modrob {}.\n",
        env!("CARGO_PKG_VERSION")
    );
    for r in reads {
        h.push_str(&format!(
            "node {} (serial {}): {} bytes, CRC-32 {:#010x}\n",
            r.node,
            r.identity.serial,
            r.bytes.len(),
            modrob_canopen::records::crc_trailer(&r.bytes)
        ));
    }
    h
}

fn note_identity(r: &ReadRecord) {
    if r.identity != r.record.identity {
        crate::errln!(
            "note: node {} (serial {}): the record's identity (serial {}) differs from 0x1018; the module takes it at its next reset",
            r.node,
            r.identity.serial,
            r.record.identity.serial
        );
    }
}

/// Reads the records of `nodes` (all answering ones if `None`); failures are printed, and
/// returned as the count of them.
fn read_all(
    bus: &mut dyn CanBus,
    opts: &RecordOptions,
    addr: &str,
    node: Option<u8>,
) -> anyhow::Result<(Vec<ReadRecord>, usize)> {
    let nodes: Vec<u8> = match node {
        Some(n) => vec![n],
        None => answering(bus, opts, addr)?.iter().map(|a| a.node).collect(),
    };
    let mut out = Vec::new();
    let mut failed = 0;
    for n in nodes {
        match read_record(bus, node_id(n)?, opts) {
            Ok(r) => {
                note_identity(&r);
                out.push(r);
            }
            Err(e) => {
                crate::errln!("error: {e}");
                failed += 1;
            }
        }
    }
    Ok((out, failed))
}

fn toml_of(addr: &str, reads: &[&ReadRecord]) -> anyhow::Result<String> {
    let recs: Vec<ModuleRecord> = reads.iter().map(|r| r.record.clone()).collect();
    records_to_toml(&recs, &header(addr, reads)).context("writing the records as TOML")
}

pub fn read(a: ReadArgs) -> anyhow::Result<ExitCode> {
    modrob_rt::bus_cycle::install_signal_handlers();
    let (mut bus, opts) = open(&a.bus)?;
    let addr = a.bus.bus.clone();
    let (reads, failed) = bus.with(|b| read_all(b, &opts, &addr, a.node))?;
    if reads.is_empty() {
        anyhow::bail!("{addr}: no record read");
    }
    let refs: Vec<&ReadRecord> = reads.iter().collect();
    let text = toml_of(&addr, &refs)?;
    match &a.output {
        Some(p) => {
            std::fs::write(p, &text).with_context(|| format!("writing {}", p.display()))?;
            for r in &reads {
                crate::outln!(
                    "node {} (serial {}): module {}, {} bytes -> {}",
                    r.node,
                    r.identity.serial,
                    printable(&r.record.name),
                    r.bytes.len(),
                    p.display()
                );
            }
        }
        None => crate::outln!("{}", text.trim_end()),
    }
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn print_write(r: &WriteReport, name: &str) {
    crate::outln!(
        "node {} (serial {}): record of {name} written, {} bytes, CRC-32 {:#010x} -> {:#010x}, read back identical, locked{}; {:.1} ms bus time, {} frames sent, {} received",
        r.node,
        r.serial,
        r.bytes,
        r.old_crc,
        r.new_crc,
        if r.identity_forced {
            " (identity differs from 0x1018: taken at the next reset)"
        } else {
            ""
        },
        r.bus_time.as_micros() as f64 / 1000.0,
        r.frames.0,
        r.frames.1
    );
}

/// `FILE.toml#MODULE` → (file, module).
fn split_spec(spec: &str) -> anyhow::Result<(PathBuf, String)> {
    match spec.rsplit_once('#') {
        Some((f, m)) if !m.is_empty() => {
            let file = if f.is_empty() {
                modrob_records::default_modules()
            } else {
                PathBuf::from(f)
            };
            Ok((file, m.to_string()))
        }
        _ => anyhow::bail!(
            "{spec:?}: expected FILE.toml#MODULE (e.g. data/modules/schunk-lwa4p.toml#PB1.1; #MODULE alone: the bundled file)"
        ),
    }
}

pub fn write(a: WriteArgs) -> anyhow::Result<ExitCode> {
    modrob_rt::bus_cycle::install_signal_handlers();
    let (file, module) = split_spec(&a.record)?;
    // Validated before the bus is even opened.
    let (rec, _) = match super::record::module_record(&file, &module)? {
        Ok(r) => r,
        Err(code) => return Ok(code),
    };
    let (mut bus, mut opts) = open(&a.bus)?;
    opts.force_identity = a.force_identity;
    let node = node_id(a.node)?;
    let name = printable(&rec.name).to_string();
    let r = match (&mut bus, a.sim_cut) {
        (Opened::Sim(asm), Some(cut)) => {
            let k = usize::from(a.node) - 1;
            if k >= asm.len() {
                anyhow::bail!(
                    "--node {}: the simulated arm has nodes 1..={}",
                    a.node,
                    asm.len()
                );
            }
            let r = write_record(
                &mut PowerCutBus::new(asm, k, a.node, cut),
                node,
                &rec,
                &opts,
            );
            // Let the module come back, then say what it serves.
            let t = asm.now() + Duration::from_millis(20);
            asm.client().advance_until(t);
            let served = read_record(&mut SimBus(&mut **asm), node, &opts);
            let what = match &served {
                Ok(s) if s.record == rec => "the new record".to_string(),
                Ok(s) if s.record == asm.records()[k] => "the old record".to_string(),
                Ok(_) => "a record that is neither the old nor the new one".to_string(),
                Err(e) => format!("no record ({e})"),
            };
            crate::errln!(
                "simulated power cut ({cut:?}): after power-up node {} serves {what}",
                a.node
            );
            r
        }
        (_, Some(_)) => {
            anyhow::bail!("--sim-cut needs the simulated bus (--bus sim:FILE.toml#ASSEMBLY)")
        }
        (bus, None) => bus.with(|b| write_record(b, node, &rec, &opts)),
    };
    let r = r.with_context(|| format!("writing {} to node {}", a.record, a.node))?;
    print_write(&r, &name);
    Ok(ExitCode::SUCCESS)
}

fn backup_name(serial: u32) -> String {
    format!("serial-{serial}.toml")
}

pub fn backup(a: BackupArgs) -> anyhow::Result<ExitCode> {
    modrob_rt::bus_cycle::install_signal_handlers();
    let (mut bus, opts) = open(&a.bus)?;
    let addr = a.bus.bus.clone();
    let (reads, failed) = bus.with(|b| read_all(b, &opts, &addr, None))?;
    std::fs::create_dir_all(&a.dir).with_context(|| format!("creating {}", a.dir.display()))?;
    for r in &reads {
        let path = a.dir.join(backup_name(r.identity.serial));
        let text = toml_of(&addr, &[r])?;
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        crate::outln!(
            "node {} (serial {}): module {}, {} bytes -> {}",
            r.node,
            r.identity.serial,
            printable(&r.record.name),
            r.bytes.len(),
            path.display()
        );
    }
    if failed > 0 {
        anyhow::bail!(
            "backup incomplete: {failed} module(s) could not be read (above); {} written",
            reads.len()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Every record of the `*.toml` files of `dir`, by serial, with its file; every file loaded and
/// validated, duplicate serials refused.
fn load_dir(dir: &Path) -> anyhow::Result<BTreeMap<u32, (ModuleRecord, PathBuf)>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    if files.is_empty() {
        anyhow::bail!("{}: no *.toml files", dir.display());
    }
    let mut out: BTreeMap<u32, (ModuleRecord, PathBuf)> = BTreeMap::new();
    let mut problems = Vec::new();
    for p in files {
        match CharacterizationFile::load(&p) {
            Ok(f) => {
                for m in f.modules() {
                    let s = m.record.identity.serial;
                    if let Some((_, other)) = out.get(&s) {
                        problems.push(format!(
                            "{}: module {} has serial {s}, as has a module of {}",
                            p.display(),
                            printable(&m.name),
                            other.display()
                        ));
                    } else {
                        out.insert(s, (m.record.clone(), p.clone()));
                    }
                }
            }
            Err(e) => {
                for q in e.problems() {
                    problems.push(format!("{}: {q}", p.display()));
                }
            }
        }
    }
    if !problems.is_empty() {
        anyhow::bail!(
            "{} refused, nothing was written:\n  {}",
            dir.display(),
            problems.join("\n  ")
        );
    }
    Ok(out)
}

pub fn restore(a: RestoreArgs) -> anyhow::Result<ExitCode> {
    modrob_rt::bus_cycle::install_signal_handlers();
    let records = load_dir(&a.dir)?;
    let (mut bus, mut opts) = open(&a.bus)?;
    opts.force_identity = a.force_identity;
    let addr = a.bus.bus.clone();
    bus.with(|b| -> anyhow::Result<ExitCode> {
        let found = answering(b, &opts, &addr)?;
        let mut problems = Vec::new();
        for (s, (_, p)) in &records {
            if !found.iter().any(|f| f.serial == *s) {
                problems.push(format!(
                    "unknown serial {s} ({}): no module on the bus has it",
                    p.display()
                ));
            }
        }
        for f in &found {
            if !records.contains_key(&f.serial) {
                problems.push(format!(
                    "missing serial {}: node {} has no record in {}",
                    f.serial,
                    f.node,
                    a.dir.display()
                ));
            }
        }
        // Every identity checked before anything is written (the serials agree by now).
        if problems.is_empty() && !opts.force_identity {
            for f in &found {
                let (rec, path) = &records[&f.serial];
                let module = identity(b, node_id(f.node)?, &opts)?;
                if module != rec.identity {
                    problems.push(format!(
                        "{}: node {} (serial {}) is vendor {:#x}, product {}, revision {} (0x1018); the file says vendor {:#x}, product {}, revision {} (--force-identity writes it anyway)",
                        path.display(),
                        f.node,
                        f.serial,
                        module.vendor_id,
                        module.product_code,
                        module.revision,
                        rec.identity.vendor_id,
                        rec.identity.product_code,
                        rec.identity.revision
                    ));
                }
            }
        }
        if !problems.is_empty() {
            anyhow::bail!(
                "restore refused, nothing was written:\n  {}",
                problems.join("\n  ")
            );
        }
        let mut done: Vec<String> = Vec::new();
        for f in &found {
            let (rec, path) = &records[&f.serial];
            match write_record(b, node_id(f.node)?, rec, &opts) {
                Ok(r) => {
                    print_write(&r, &printable(&rec.name).to_string());
                    done.push(format!("node {} (serial {})", f.node, f.serial));
                }
                Err(e) => {
                    let left: Vec<String> = found
                        .iter()
                        .skip(done.len() + 1)
                        .map(|g| format!("node {} (serial {})", g.node, g.serial))
                        .collect();
                    anyhow::bail!(
                        "{}: {e}\n  restored before the failure: {}\n  not attempted: {}",
                        path.display(),
                        if done.is_empty() {
                            "none".into()
                        } else {
                            done.join(", ")
                        },
                        if left.is_empty() {
                            "none".into()
                        } else {
                            left.join(", ")
                        }
                    );
                }
            }
        }
        Ok(ExitCode::SUCCESS)
    })
}
