//! The host's commissioning service: from power-up to a validated model, over any [`CanBus`].
//!
//! [`commission`] runs the CANopen master sequence:
//!
//! 1. **reset** — NMT *reset communication* to all nodes, the global LSS un-configure queued
//!    right behind it (switch state global, node-ID 0xFF, switch to waiting: the firmware keeps
//!    a module in LSS configuration state reachable until it leaves it, so the un-configure is
//!    not lost to the enable lines dropping on the same frame); nodes that had a node-ID boot up;
//!    if any did, a second reset communication shows who still has one — a module behind an
//!    unconfigured one, unreachable for LSS until the scan has enabled it: the round is repeated
//!    after the scan (a repeated round un-configures the remaining ones one by one by LSS
//!    address read from 0x1018, most distal first, for firmware without the latch), with the
//!    addresses found as first guesses;
//! 2. **addressing** — chain-order addressing
//!    ([`addressing::chain_scan`]: node-ID k = k-th module from the base; the base module's
//!    address read with the LSS inquire services — only its serial when known modules are
//!    given — every further one by Fastscan with guesses, ordered by what the host knows:
//!    [`LssTiming::known`], [`LssTiming::expected`]) or,
//!    without chain lines, Fastscan with the order given by the user as a list of serials
//!    ([`addressing::ordered_scan`]); the LSS address *is* the module's 0x1018 identity (CiA 305),
//!    so identities need no extra SDO reads;
//! 3. **boot-up** — every addressed node must send its NMT boot-up (a second one means it reset);
//! 4. **upload** — block upload of every record (0x2000; the SDO client falls back to segmented
//!    when a module refuses block transfer), then decode (version, CRC-32), validate, and check
//!    the record's identity against the LSS address. In chain mode each record is uploaded
//!    during the scan, right after its module booted, while the stuck-high probe of that
//!    position is outstanding — the probe's window would otherwise be idle bus time (the
//!    `Timing` phases report that time as upload time);
//! 5. **synthesis** — [`Model::from_validated`] (paper §III);
//! 6. **configure** — heartbeat producer time (0x1017) and, if asked, the consumer time of the
//!    host's heartbeat (0x1016:1) on every module. The PDO mappings are left at the firmware
//!    defaults, which already are the mapping the real-time loop uses (RPDO1 = the torque group
//!    frame of `protocol::pdo`, TPDO1 = position + velocity).
//!
//! Every wait has a timeout and every exchange bounded retries (LSS: [`LssTiming`], SDO:
//! `protocol::sdo::client::ClientConfig`, the whole sequence: [`CommissionOptions::attempts`] for
//! the faults a restart can cure — a node that reset, a module lost during Fastscan, a missing
//! boot-up). On top of that **every phase has a total time bound** ([`PhaseTimeouts`], bus
//! clock; scaled to the number of modules), enforced by the [`Link`] whatever the bus carries —
//! a flood of frames cannot keep a phase alive — and exceeding it is an error naming the phase
//! and the node ([`link::Bound`]); with [`CommissionOptions::stop`] set (the CLI passes its
//! SIGINT/SIGTERM flag) every wait ends within [`link::STOP_SLICE`] of a signal. Errors ([`CommissionError`]) name the node, the serial when known, and the phase.
//! **Nothing half-applied:** a [`Commissioned`] (with its model) exists only if every record
//! decoded, validated and synthesized.
//!
//! [`watch`] then supervises the assembly (heartbeats, boot-ups, a periodic "anybody new?" LSS
//! probe) and re-commissions after a module was added, removed or swapped.

pub mod addressing;
pub mod bound;
mod error;
pub mod link;
pub mod report;
pub mod sdo;
pub mod watch;

use std::time::Instant as WallInstant;

use protocol::cob::NodeId;
use protocol::profile;
use protocol::record::{self, MAX_ENCODED_LEN, ModuleKind, ModuleRecord, ValidatedRecord};
use protocol::sdo::client::{ClientConfig, Mode};
use protocol::time::Duration;

pub use addressing::{Assigned, LssTiming};
pub use error::{CommissionError, Phase};
pub use link::{Link, StopFlag};
pub use watch::{Change, WatchOptions, WatchOutcome, watch};

use crate::bus::CanBus;
use modrob_model::{Model, SynthesisOptions};

/// How node-IDs are assigned.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Addressing {
    /// Chain-order addressing over the daisy-chain enable lines.
    Chain,
    /// No chain lines: Fastscan, node-ID k for the k-th serial of this list (base first).
    Ordered(Vec<u32>),
}

/// Options of [`commission`].
#[derive(Clone, Debug, PartialEq)]
pub struct CommissionOptions {
    /// Chain order or a user-given order.
    pub addressing: Addressing,
    /// Number of modules the user expects; fewer found is an error naming the gap.
    pub expected_modules: Option<usize>,
    /// LSS timing.
    pub lss: LssTiming,
    /// SDO client settings (timeout per frame, retries, block size).
    pub sdo: ClientConfig,
    /// Wait for boot-ups after addressing.
    pub boot_up_timeout: Duration,
    /// Heartbeat producer period written to every module's 0x1017 (`None`: left as is).
    pub heartbeat_period: Option<Duration>,
    /// The host's heartbeat as every module's consumer entry 0x1016:1 (host node-ID, timeout).
    /// Only set this if the host then produces that heartbeat (modules fault without it).
    pub host_heartbeat: Option<(u8, Duration)>,
    /// Runs of the whole sequence for faults a restart can cure (≥ 1).
    pub attempts: u8,
    /// Model synthesis options.
    pub synthesis: SynthesisOptions,
    /// Total time bound of every phase (bus clock).
    pub timeouts: PhaseTimeouts,
    /// Stop request (SIGINT/SIGTERM): every wait ends with [`crate::bus::BusError::Interrupted`]
    /// once it is set.
    pub stop: Option<StopFlag>,
}

/// Total time bounds of the commissioning phases, bus clock (virtual time on the simulated bus,
/// wall time on a real one). Each counts from the start of its phase, whatever frames arrive;
/// exceeding one ends commissioning with an error naming the phase and the node
/// (`… did not end within its bound of N ms`). The boot-up wait is bounded by
/// [`CommissionOptions::boot_up_timeout`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PhaseTimeouts {
    /// The reset: NMT reset communication, the LSS un-configure, the boot-ups of nodes that
    /// kept a node-ID, until the bus was quiet for one LSS window.
    pub reset: Duration,
    /// LSS addressing: this much for the scan, plus [`PhaseTimeouts::addressing_per_module`]
    /// for every module addressed (record uploads interleaved with the scan are not counted).
    pub addressing: Duration,
    /// Added to the addressing bound per module addressed.
    pub addressing_per_module: Duration,
    /// The record upload of one module (every retry of the SDO client included).
    pub upload_per_module: Duration,
    /// The configuration (heartbeat objects) of one module.
    pub configure_per_module: Duration,
}

impl PhaseTimeouts {
    /// For a real bus: reset 2 s, addressing 2 s + 2 s per module, upload 2 s per module,
    /// configuration 1 s per module — 10–100× what each takes on a healthy bus.
    pub const fn real_bus() -> Self {
        PhaseTimeouts {
            reset: Duration::from_secs(2),
            addressing: Duration::from_secs(2),
            addressing_per_module: Duration::from_secs(2),
            upload_per_module: Duration::from_secs(2),
            configure_per_module: Duration::from_secs(1),
        }
    }

    /// For the simulated bus (virtual time): reset 0.5 s, addressing 0.5 s + 1 s per module,
    /// upload 0.2 s per module, configuration 0.1 s per module.
    pub const fn virtual_time() -> Self {
        PhaseTimeouts {
            reset: Duration::from_millis(500),
            addressing: Duration::from_millis(500),
            addressing_per_module: Duration::from_secs(1),
            upload_per_module: Duration::from_millis(200),
            configure_per_module: Duration::from_millis(100),
        }
    }

    /// Every bound (the per-module ones per module) set to `d` (`--phase-timeout-ms`).
    pub const fn all(d: Duration) -> Self {
        PhaseTimeouts {
            reset: d,
            addressing: d,
            addressing_per_module: d,
            upload_per_module: d,
            configure_per_module: d,
        }
    }
}

impl CommissionOptions {
    /// For a real bus (SocketCAN, socketcand): LSS windows of 10 ms, SDO timeout 100 ms.
    pub fn real_bus() -> Self {
        CommissionOptions {
            addressing: Addressing::Chain,
            expected_modules: None,
            lss: LssTiming {
                window: Duration::from_millis(10),
                confirm_timeout: Duration::from_millis(50),
                settle: Duration::from_millis(2),
                retries: 2,
                verify_single_enabled: true,
                known: Vec::new(),
                fast: true,
                inquire_first: true,
                expected: Vec::new(),
                decide_by_arbitration: false,
            },
            sdo: ClientConfig {
                timeout: Duration::from_millis(100),
                retries: 2,
                blksize: 127,
                crc: true,
            },
            boot_up_timeout: Duration::from_millis(200),
            heartbeat_period: Some(Duration::from_millis(100)),
            host_heartbeat: None,
            attempts: 2,
            synthesis: SynthesisOptions::default(),
            timeouts: PhaseTimeouts::real_bus(),
            stop: None,
        }
    }

    /// For the in-process simulated bus at 1 Mbit/s (virtual time; the simulated firmware
    /// answers an LSS request the moment it has received it): LSS window 200 µs after the probe
    /// is estimated to be sent (one worst-case 8-byte answer = 135 µs + 65 µs for a slave's
    /// latency; a frame that takes the bus first extends the window), stuck-high probes decided
    /// by arbitration order, SDO timeout 5 ms.
    pub fn virtual_time() -> Self {
        CommissionOptions {
            lss: LssTiming {
                window: Duration::from_micros(200),
                confirm_timeout: Duration::from_millis(2),
                settle: Duration::ZERO,
                retries: 2,
                verify_single_enabled: true,
                known: Vec::new(),
                fast: true,
                inquire_first: true,
                expected: Vec::new(),
                decide_by_arbitration: true,
            },
            sdo: ClientConfig {
                timeout: Duration::from_millis(5),
                retries: 2,
                blksize: 127,
                crc: true,
            },
            boot_up_timeout: Duration::from_millis(5),
            timeouts: PhaseTimeouts::virtual_time(),
            ..Self::real_bus()
        }
    }
}

impl Default for CommissionOptions {
    fn default() -> Self {
        Self::real_bus()
    }
}

/// One commissioned module.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModuleInfo {
    /// Node-ID (chain position from the base, 1-based).
    pub node_id: u8,
    /// Serial (0x1018:4).
    pub serial: u32,
    /// Name from the record.
    pub name: String,
    /// Kind from the record.
    pub kind: ModuleKind,
    /// Version byte of the served record.
    pub record_version: u8,
    /// Vendor id (0x1018:1).
    pub vendor_id: u32,
    /// Product code (0x1018:2).
    pub product_code: u32,
    /// Revision (0x1018:3).
    pub revision: u32,
    /// Encoded record length, bytes.
    pub record_len: usize,
}

/// Where the time went.
#[derive(Clone, Debug, PartialEq)]
pub struct Timing {
    /// Bus time from the first frame of the successful attempt to the end, ms (virtual time on the
    /// simulated bus).
    pub bus_ms: f64,
    /// Frames sent and received by the host in the successful attempt.
    pub frames: u64,
    /// Wall-clock time of the whole call, ms.
    pub wall_ms: f64,
    /// Host CPU time of the successful attempt, ms, excluding time inside the bus backend (which,
    /// for the simulated bus, runs the simulated modules). Synthesis included.
    pub cpu_ms: f64,
    /// Bus time per phase, ms, in order: reset, addressing, boot-up, upload, synthesis, configure.
    pub phases: Vec<(String, f64)>,
    /// Attempts made (1 = no restart).
    pub attempts: u8,
}

/// A commissioned assembly: modules in chain order, their records, the model.
#[derive(Clone, Debug)]
pub struct Commissioned {
    /// Modules, base first.
    pub modules: Vec<ModuleInfo>,
    /// Decoded, validated records, base first.
    pub records: Vec<ModuleRecord>,
    /// The synthesized model.
    pub model: Model,
    /// Timing.
    pub timing: Timing,
    /// Retries and fallbacks that happened on the way (each names node and serial).
    pub notes: Vec<String>,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Runs the commissioning sequence (see the module docs) on `bus`.
pub fn commission<B: CanBus + ?Sized>(
    bus: &mut B,
    opts: &CommissionOptions,
) -> Result<Commissioned, CommissionError> {
    let wall = WallInstant::now();
    let mut notes = Vec::new();
    let attempts = opts.attempts.max(1);
    tracing::info!(addressing = ?opts.addressing, "commissioning: start");
    let mut attempt = 0u8;
    loop {
        attempt += 1;
        match attempt_once(bus, opts, &mut notes) {
            Ok(mut c) => {
                c.timing.wall_ms = wall.elapsed().as_secs_f64() * 1e3;
                c.timing.attempts = attempt;
                tracing::info!(
                    modules = c.modules.len(),
                    bus_ms = c.timing.bus_ms,
                    wall_ms = c.timing.wall_ms,
                    frames = c.timing.frames,
                    attempts = attempt,
                    "commissioning: done"
                );
                c.notes = notes;
                return Ok(c);
            }
            Err(e)
                if e.is_retryable()
                    && attempt < attempts
                    && !opts.stop.is_some_and(StopFlag::is_set) =>
            {
                tracing::warn!(attempt, error = %e, "commissioning: attempt failed, restarting");
                notes.push(format!("attempt {attempt} restarted: {e}"));
            }
            Err(e) => {
                tracing::warn!(attempt, error = %e, "commissioning: failed");
                return Err(e);
            }
        }
    }
}

fn attempt_once<B: CanBus + ?Sized>(
    bus: &mut B,
    opts: &CommissionOptions,
    notes: &mut Vec<String>,
) -> Result<Commissioned, CommissionError> {
    let cpu0 = link::thread_cpu();
    let mut link = Link::new(bus);
    link.set_stop(opts.stop);
    let t0 = link.now();
    let mut phases: Vec<(String, f64)> = Vec::with_capacity(6);
    let mut mark = t0;
    // Ends phase `name` now; `shift` moves bus time from this phase to a later one (+) or from
    // an earlier one into this (−), for the uploads interleaved with the scan.
    let mut phase_done =
        |name: &str, link: &Link<'_, B>, phases: &mut Vec<(String, f64)>, shift: f64| {
            let now = link.now();
            let bus_ms = ms(now - mark) - shift;
            tracing::info!(phase = name, bus_ms, "commissioning: phase done");
            phases.push((name.to_string(), bus_ms));
            mark = now;
        };
    let bus_err = |phase: Phase| move |source| CommissionError::Bus { phase, source };

    // 1. + 2. NMT reset communication: nodes that still have a node-ID (an earlier
    // commissioning, stored IDs) boot up. They are un-configured globally — the firmware keeps a
    // module in LSS configuration state reachable until it leaves it, so the switch to waiting
    // reaches every module although the enable lines drop from the base outwards on that very
    // frame — and a second reset communication shows who still has a node-ID: a module behind
    // an unconfigured one (enable input low, LSS cannot reach it) or, on a repeated round, one
    // whose firmware lacks that latch; on a repeated round those are un-configured one by one by
    // LSS address (read from 0x1018), most distal first. Then scan. A node that kept its node-ID
    // sat behind an unconfigured module; after the scan its input is high: repeat (≤ 3 times).
    let mut stale_rounds = 0u8;
    let mut lss = opts.lss.clone();
    let mut up;
    let mut scan_time;
    let tmo = opts.timeouts;
    link.bound("reset".into(), tmo.reset);
    let assigned = loop {
        // The global un-configure is queued right behind the reset (every node acts on the
        // frames in order), so the wait for boot-ups overlaps it.
        let stale = reset_communication(&mut link, opts, true)?;
        if stale_rounds == 0 {
            phase_done("reset", &link, &mut phases, 0.0);
            let limit = match &opts.addressing {
                Addressing::Chain => tmo.addressing,
                Addressing::Ordered(order) => {
                    tmo.addressing + tmo.addressing_per_module * order.len().max(1) as u32
                }
            };
            link.bound("addressing".into(), limit);
        }
        let mut still: Vec<NodeId> = Vec::new();
        if !stale.is_empty() {
            still = reset_communication(&mut link, opts, false)?;
            if stale_rounds > 0 && !still.is_empty() {
                for n in still.iter().rev() {
                    match read_identity(&mut link, *n, opts.sdo) {
                        Ok(Some(a)) => {
                            addressing::unconfigure_one(&mut link, &lss, &a)
                                .map_err(bus_err(Phase::Addressing))?;
                        }
                        Ok(None) => {}
                        Err(source) => {
                            return Err(CommissionError::Bus {
                                phase: Phase::Addressing,
                                source,
                            });
                        }
                    }
                }
                addressing::unconfigure_all(&mut link, &lss, true)
                    .map_err(bus_err(Phase::Addressing))?;
            }
        }
        // With nodes left configured the round will probably be repeated: upload after the scan
        // then, not during it (the records would be uploaded twice).
        let interleave = still.is_empty();
        // The records are uploaded during the scan, each right after its module booted, while
        // the stuck-high probe of that position is outstanding (see `addressing::chain_scan`).
        up = Uploader::new(opts);
        let scan_t0 = link.now();
        let assigned = match &opts.addressing {
            Addressing::Chain => addressing::chain_scan(&mut link, &lss, &mut |l, a| {
                l.extend_bound(tmo.addressing_per_module);
                if interleave {
                    up.catch_up(l, a)
                } else {
                    Ok(())
                }
            })
            .map_err(|e| match e {
                addressing::ScanError::Addressing(e) => CommissionError::from_addressing(e),
                addressing::ScanError::Work(e) => e,
            }),
            Addressing::Ordered(order) => addressing::ordered_scan(&mut link, &lss, order)
                .map_err(CommissionError::from_addressing),
        };
        // Nobody answered before the bound while other traffic was seen: say what was seen.
        let assigned = match assigned {
            Err(CommissionError::Bus {
                source: crate::bus::BusError::Bound { .. },
                ..
            }) if link.identify_answers == 0 && link.foreign > 0 => {
                return Err(CommissionError::NoAnswerBusBusy {
                    frames: link.foreign,
                    ids: link.foreign_ids.clone(),
                });
            }
            r => r?,
        };
        scan_time = link.now() - scan_t0;
        // Still-configured nodes that were not reached?
        let reached = |n: &NodeId| assigned.iter().any(|a| a.node == *n);
        if still.iter().all(reached)
            || stale_rounds >= 3
            || !matches!(opts.addressing, Addressing::Chain)
        {
            break assigned;
        }
        stale_rounds += 1;
        // The repeated scan confirms what this one found first.
        lss.expected = assigned
            .iter()
            .map(|a| a.address)
            .chain(opts.lss.expected.iter().skip(assigned.len()).copied())
            .collect();
        notes.push(format!(
            "nodes {:?} kept node-IDs behind an unconfigured module; addressing repeated",
            still.iter().map(|n| n.get()).collect::<Vec<_>>()
        ));
    };
    if assigned.is_empty() && link.foreign > 0 {
        return Err(CommissionError::NoAnswerBusBusy {
            frames: link.foreign,
            ids: link.foreign_ids.clone(),
        });
    }
    check_assigned(&assigned, opts)?;
    // Bus time of the uploads interleaved with the last scan is reported as upload time.
    let interleaved = ms(up.bus_time.min(scan_time));
    phase_done("addressing", &link, &mut phases, interleaved);
    let chain_end = assigned.len();
    link.clear_bound();

    // 3. boot-ups
    wait_boot_ups(&mut link, &assigned, opts, &mut up.booted)?;
    phase_done("boot-up", &link, &mut phases, 0.0);

    // 4. records (those not uploaded during the scan), and no node may have reset since.
    up.catch_up(&mut link, &assigned)?;
    up.absorb_boot_ups(&mut link, &assigned, Phase::Upload)?;
    notes.append(&mut up.notes);
    let (modules, records): (Vec<ModuleInfo>, Vec<ValidatedRecord>) = up.done.drain(..).unzip();
    phase_done("upload", &link, &mut phases, -interleaved);

    if opts.addressing == Addressing::Chain
        && opts.expected_modules.is_none()
        && records
            .last()
            .is_some_and(|r| r.kind() != ModuleKind::EndEffector)
    {
        notes.push(format!(
            "the chain ends at node {chain_end}, which is not an end-effector: if more modules are attached, the chain line after node {chain_end} is broken or stuck low (pass the expected module count to refuse such an arm)"
        ));
    }

    // 5. synthesis
    let model = Model::from_validated(&records, &opts.synthesis)?;
    let records: Vec<ModuleRecord> = records
        .into_iter()
        .map(ValidatedRecord::into_record)
        .collect();
    phase_done("synthesis", &link, &mut phases, 0.0);

    // 6. configuration
    link.bound(
        "configuration".into(),
        tmo.configure_per_module * assigned.len() as u32,
    );
    for a in &assigned {
        if let Some(p) = opts.heartbeat_period {
            let v = u16::try_from(p.as_millis()).unwrap_or(u16::MAX);
            sdo::download(
                &mut link,
                a.node,
                opts.sdo,
                profile::PRODUCER_HEARTBEAT,
                0,
                &v.to_le_bytes(),
            )
            .map_err(|e| {
                CommissionError::sdo(Phase::Configure, a, profile::PRODUCER_HEARTBEAT, 0, e)
            })?;
        }
        if let Some((host, t)) = opts.host_heartbeat {
            let v = (u32::from(host) << 16)
                | u32::try_from(t.as_millis()).unwrap_or(0xFFFF).min(0xFFFF);
            sdo::download(
                &mut link,
                a.node,
                opts.sdo,
                profile::CONSUMER_HEARTBEAT,
                1,
                &v.to_le_bytes(),
            )
            .map_err(|e| {
                CommissionError::sdo(Phase::Configure, a, profile::CONSUMER_HEARTBEAT, 1, e)
            })?;
        }
    }
    check_resets(&mut link, &assigned, Phase::Configure)?;
    link.clear_bound();
    phase_done("configure", &link, &mut phases, 0.0);

    let frames = link.sent + link.received;
    let bus_ms = ms(link.now() - t0);
    let cpu = link::thread_cpu()
        .saturating_sub(cpu0)
        .saturating_sub(link.io_cpu());
    Ok(Commissioned {
        modules,
        records,
        model,
        timing: Timing {
            bus_ms,
            frames,
            wall_ms: 0.0,
            cpu_ms: cpu.as_secs_f64() * 1e3,
            phases,
            attempts: 1,
        },
        notes: Vec::new(),
    })
}

/// NMT *reset communication* to all nodes, with `unconfigure` followed at once by the global
/// LSS un-configure; returns the nodes that booted (had a node-ID), sorted. Waits one LSS window
/// after the reset and after every boot-up (a boot-up is due within the window; several queue
/// up), and, if any node booted, until the bus was quiet for a window.
fn reset_communication<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    opts: &CommissionOptions,
    unconfigure: bool,
) -> Result<Vec<NodeId>, CommissionError> {
    let bus_err = |source| CommissionError::Bus {
        phase: Phase::Reset,
        source,
    };
    link.take_unsolicited();
    link.nmt(0x82, None).map_err(bus_err)?;
    let w = opts.lss.window;
    let mut deadline = link.tx_done() + w;
    if unconfigure {
        addressing::send_unconfigure_all(link).map_err(bus_err)?;
    }
    for _ in 0..4096 {
        let Some(f) = link.recv(deadline).map_err(bus_err)? else {
            break;
        };
        if f.payload() == [0] && f.cob_id().is_some_and(|id| (0x701..=0x77F).contains(&id)) {
            deadline = deadline.max(link.now() + w);
        }
    }
    if link.boot_ups().next().is_some() {
        addressing::drain_quiet(link, w).map_err(bus_err)?;
    } else if unconfigure && opts.lss.settle > Duration::ZERO {
        let until = link.tx_done() + opts.lss.settle;
        link.drain_until(until).map_err(bus_err)?;
    }
    let mut booted: Vec<NodeId> = link.boot_ups().collect();
    link.take_unsolicited();
    booted.sort();
    booted.dedup();
    Ok(booted)
}

/// The LSS address of a configured node from its 0x1018 (`None` if it does not answer).
fn read_identity<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
) -> Result<Option<protocol::wire::lss::LssAddress>, crate::bus::BusError> {
    let mut parts = [0u32; 4];
    for (i, p) in parts.iter_mut().enumerate() {
        let mut b = [0u8; 4];
        match sdo::upload(
            link,
            node,
            cfg,
            profile::IDENTITY,
            i as u8 + 1,
            Mode::Segmented,
            &mut b,
        ) {
            Ok((4, _)) => *p = u32::from_le_bytes(b),
            Ok(_) => return Ok(None),
            Err(sdo::SdoFailure::Bus(e)) => return Err(e),
            Err(_) => return Ok(None),
        }
    }
    Ok(Some(protocol::wire::lss::LssAddress::from_parts(parts)))
}

fn check_assigned(assigned: &[Assigned], opts: &CommissionOptions) -> Result<(), CommissionError> {
    if assigned.is_empty() {
        return Err(CommissionError::NoModules);
    }
    for (i, a) in assigned.iter().enumerate() {
        if let Some(b) = assigned[..i]
            .iter()
            .find(|b| b.address.serial == a.address.serial)
        {
            return Err(CommissionError::DuplicateSerial {
                serial: a.address.serial,
                nodes: (b.node.get(), a.node.get()),
            });
        }
    }
    if let Addressing::Ordered(order) = &opts.addressing {
        let missing: Vec<u32> = order
            .iter()
            .filter(|s| !assigned.iter().any(|a| a.address.serial == **s))
            .copied()
            .collect();
        if !missing.is_empty() {
            return Err(CommissionError::MissingSerials {
                missing,
                found: assigned.len(),
            });
        }
    }
    if let Some(n) = opts.expected_modules
        && assigned.len() != n
    {
        let last = assigned.last().map(|a| (a.node.get(), a.address.serial));
        return Err(CommissionError::Missing {
            found: assigned.len(),
            expected: n,
            last,
        });
    }
    Ok(())
}

fn wait_boot_ups<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    assigned: &[Assigned],
    opts: &CommissionOptions,
    booted: &mut Vec<NodeId>,
) -> Result<(), CommissionError> {
    let deadline = link.now() + opts.boot_up_timeout;
    loop {
        absorb_boot_ups(link, assigned, booted, Phase::BootUp)?;
        if assigned.iter().all(|a| booted.contains(&a.node)) {
            return Ok(());
        }
        if link.now() >= deadline {
            break;
        }
        link.recv(deadline).map_err(|source| CommissionError::Bus {
            phase: Phase::BootUp,
            source,
        })?;
    }
    absorb_boot_ups(link, assigned, booted, Phase::BootUp)?;
    match assigned.iter().find(|a| !booted.contains(&a.node)) {
        None => Ok(()),
        Some(a) => Err(CommissionError::NoBootUp {
            node: a.node.get(),
            serial: a.address.serial,
        }),
    }
}

/// Takes the boot-ups noted so far: the first of an addressed node is the one its addressing
/// causes (noted in `booted`); a second means the node reset.
fn absorb_boot_ups<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    assigned: &[Assigned],
    booted: &mut Vec<NodeId>,
    phase: Phase,
) -> Result<(), CommissionError> {
    for u in link.take_unsolicited() {
        if let link::Unsolicited::BootUp(n, _) = u
            && let Some(a) = assigned.iter().find(|a| a.node == n)
        {
            if booted.contains(&n) {
                return Err(CommissionError::NodeReset {
                    node: n.get(),
                    serial: a.address.serial,
                    phase,
                });
            }
            booted.push(n);
        }
    }
    Ok(())
}

/// The record uploads of one scan, in chain order — each record uploaded (block transfer,
/// segmented fallback), decoded (version, CRC-32), validated and checked against the module's
/// LSS address — and the boot-ups seen.
struct Uploader<'o> {
    opts: &'o CommissionOptions,
    buf: Vec<u8>,
    /// Modules done, chain order.
    done: Vec<(ModuleInfo, ValidatedRecord)>,
    /// Addressed nodes whose boot-up was seen.
    booted: Vec<NodeId>,
    /// Retries and fallbacks.
    notes: Vec<String>,
    /// Bus time spent uploading.
    bus_time: Duration,
}

impl<'o> Uploader<'o> {
    fn new(opts: &'o CommissionOptions) -> Self {
        Uploader {
            opts,
            buf: vec![0u8; MAX_ENCODED_LEN],
            done: Vec::with_capacity(16),
            booted: Vec::with_capacity(16),
            notes: Vec::new(),
            bus_time: Duration::ZERO,
        }
    }

    fn absorb_boot_ups<B: CanBus + ?Sized>(
        &mut self,
        link: &mut Link<'_, B>,
        assigned: &[Assigned],
        phase: Phase,
    ) -> Result<(), CommissionError> {
        absorb_boot_ups(link, assigned, &mut self.booted, phase)
    }

    /// Uploads the records of the modules in `assigned` not done yet (chain order).
    fn catch_up<B: CanBus + ?Sized>(
        &mut self,
        link: &mut Link<'_, B>,
        assigned: &[Assigned],
    ) -> Result<(), CommissionError> {
        self.absorb_boot_ups(link, assigned, Phase::Upload)?;
        while let Some(a) = assigned.get(self.done.len()) {
            let t = link.now();
            let r = self.upload_one(link, a);
            self.bus_time += link.now() - t;
            self.done.push(r?);
            self.absorb_boot_ups(link, assigned, Phase::Upload)?;
        }
        Ok(())
    }

    fn upload_one<B: CanBus + ?Sized>(
        &mut self,
        link: &mut Link<'_, B>,
        a: &Assigned,
    ) -> Result<(ModuleInfo, ValidatedRecord), CommissionError> {
        let serial = a.address.serial;
        // Its own bound; time spent here does not count against the addressing bound.
        let t0 = link.now();
        let outer = link.bound(
            format!("record upload of node {} (serial {serial})", a.node.get()),
            self.opts.timeouts.upload_per_module,
        );
        let r = sdo::upload(
            link,
            a.node,
            self.opts.sdo,
            profile::RECORD,
            0,
            Mode::Block,
            &mut self.buf,
        );
        let pause = link.now() - t0;
        link.restore_bound(outer, pause);
        let (len, n) =
            r.map_err(|e| CommissionError::sdo(Phase::Upload, a, profile::RECORD, 0, e))?;
        tracing::debug!(
            node = a.node.get(),
            serial,
            bytes = len,
            bus_ms = ms(pause),
            retries = n.retries,
            segmented = n.fell_back,
            "commissioning: record uploaded"
        );
        if n.retries > 0 {
            self.notes.push(format!(
                "node {} (serial {serial}): record upload retried {} time(s)",
                a.node.get(),
                n.retries
            ));
        }
        if n.fell_back {
            self.notes.push(format!(
                "node {} (serial {serial}): block upload refused, segmented upload used",
                a.node.get()
            ));
        }
        let bytes = &self.buf[..len];
        let rec = record::decode(bytes).map_err(|reason| CommissionError::Record {
            node: a.node.get(),
            serial,
            len,
            reason,
        })?;
        let rec = ValidatedRecord::new(rec).map_err(|error| CommissionError::Invalid {
            node: a.node.get(),
            serial,
            error,
        })?;
        let id = rec.identity;
        let lss = a.address;
        if (id.vendor_id, id.product_code, id.revision, id.serial)
            != (lss.vendor, lss.product, lss.revision, lss.serial)
        {
            return Err(CommissionError::IdentityMismatch {
                node: a.node.get(),
                lss: format!(
                    "{:#x}/{:#x}/{:#x}/{}",
                    lss.vendor, lss.product, lss.revision, lss.serial
                ),
                record: format!(
                    "{:#x}/{:#x}/{:#x}/{}",
                    id.vendor_id, id.product_code, id.revision, id.serial
                ),
            });
        }
        let info = ModuleInfo {
            node_id: a.node.get(),
            serial,
            name: rec.name.to_string(),
            kind: rec.kind(),
            record_version: bytes.first().copied().unwrap_or(0),
            vendor_id: id.vendor_id,
            product_code: id.product_code,
            revision: id.revision,
            record_len: len,
        };
        Ok((info, rec))
    }
}

/// A boot-up from an addressed node after its addressing means it reset (lost its node-ID
/// assignment or restarted its communication).
fn check_resets<B: CanBus + ?Sized>(
    link: &mut Link<'_, B>,
    assigned: &[Assigned],
    phase: Phase,
) -> Result<(), CommissionError> {
    for u in link.take_unsolicited() {
        if let link::Unsolicited::BootUp(n, _) = u
            && let Some(a) = assigned.iter().find(|a| a.node == n)
        {
            return Err(CommissionError::NodeReset {
                node: n.get(),
                serial: a.address.serial,
                phase,
            });
        }
    }
    Ok(())
}
