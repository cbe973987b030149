//! The host's commissioning service: from power-up to a validated model, over any [`CanBus`].
//!
//! [`commission`] is a thin [`pump`] over the one sans-IO CANopen master,
//! `protocol::master::Master` (read its module docs for the protocol: reset, chain-order
//! addressing by LSS rule 5 without an identity scan, the un-configure rounds for modules that
//! kept a node-ID, the stuck-high check, the concurrent serial reads and record uploads, the
//! ordered mode without chain lines). What this module adds is about the host:
//!
//! 1. **options → master settings** ([`CommissionOptions`]: [`LssTiming`], SDO settings, the
//!    order of [`Addressing::Ordered`]);
//! 2. **total time bounds** per phase ([`PhaseTimeouts`], bus clock, enforced by the pump's
//!    `check` whatever the bus carries): the addressing (reset included) and every node's
//!    record upload (counted from its assignment) and the configuration; exceeding one is
//!    [`CommissionError::Bus`] with [`BusError::Bound`] naming the phase and the node; with
//!    [`CommissionOptions::stop`] set (the CLI passes its SIGINT/SIGTERM flag) every wait ends
//!    within [`blocking::STOP_SLICE`] of a signal;
//! 3. **the host's checks** of what the master found: the number of modules expected, serials
//!    unique;
//! 4. **synthesis** — [`Model::from_validated`] (paper §III) — and only then
//! 5. **configure** — [`protocol::master::Master::configure`]: heartbeat producer time
//!    (0x1017) and, if asked, the consumer time of the host's heartbeat (0x1016:1) on every
//!    module. The PDO mappings are left at the firmware defaults, which already are the mapping
//!    the real-time loop uses (RPDO1 = the torque group frame of `protocol::pdo`, TPDO1 =
//!    position + velocity);
//! 6. **restarts** ([`CommissionOptions::attempts`]) for the faults a restart can cure: a node
//!    that reset, an SDO timeout (a module that rebooted unconfigured), a Fastscan that lost its
//!    module.
//!
//! Errors ([`CommissionError`]) name the node, the serial when known, and the phase.
//! **Nothing half-applied:** a [`Commissioned`] (with its model) exists only if every record
//! decoded, validated and synthesized; the heartbeat objects are written after synthesis.
//!
//! [`watch`] then supervises the assembly (heartbeats, boot-ups, a periodic "anybody new?" LSS
//! probe) and re-commissions after a module was added, removed or swapped.

pub mod blocking;
mod error;
pub mod pump;
pub mod report;
pub mod sdo;
pub mod timing;
pub mod watch;

use std::time::Instant as WallInstant;

use protocol::cob::NodeId;
use protocol::master::{self, Config, Event, Heartbeats, Master};
use protocol::record::{self, ModuleKind, ModuleRecord, ValidatedRecord};
use protocol::sdo::client::ClientConfig;
use protocol::time::{Duration, Instant};
use protocol::wire::lss::LssAddress;

pub use blocking::{BlockingBus, StopFlag};
pub use error::{CommissionError, Phase};
pub use watch::{Change, WatchOptions, WatchOutcome, watch};

use crate::bus::{BusError, CanBus};
use modrob_model::{Model, SynthesisOptions};
use pump::{Pump, PumpError};

/// Modules one commissioning handles at most (a CANopen bus has 127 node-IDs).
pub const MAX_MODULES: usize = 127;

/// How node-IDs are assigned.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Addressing {
    /// Chain-order addressing over the daisy-chain enable lines.
    Chain,
    /// No chain lines: Fastscan, node-ID k for the k-th serial of this list (base first).
    Ordered(Vec<u32>),
}

/// LSS settings of the master.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LssTiming {
    /// One Fastscan probe window in ordered mode, and the window of the watch's "anybody new?"
    /// probe. Must cover the probe's and the answer's frame time and the slave's latency.
    pub window: Duration,
    /// Longest wait for the confirmation of *configure node-ID* (the master's
    /// `Config::lss_timeout`; it must cover the queueing behind record uploads: an LSS frame
    /// loses arbitration to every SDO frame), and the boot-up window of an un-configure round.
    pub confirm_timeout: Duration,
    /// The confirmation window after the bus fell quiet (the master's `Config::lss_quiet`;
    /// chain mode): one frame time and a slave's latency.
    pub quiet: Duration,
    /// *Configure node-ID* repeats for a position whose probe failed, and Fastscan repeats.
    pub retries: u8,
    /// Addresses of known modules (e.g. every module of a characterization file). The master
    /// needs no knowledge to find the chain; this is kept for reports (which known module sits
    /// where).
    pub known: Vec<LssAddress>,
    /// The address each position had before or is intended to have (index 0 = node 1); for
    /// reports only, like `known`.
    pub expected: Vec<LssAddress>,
}

impl LssTiming {
    /// For LSS answers that may come up to `w` late (a USB adapter with long latency, a
    /// simulated arm in an emulated guest): `w` as the probe window and the quiet window, and at
    /// least `2 w` as the confirmation timeout.
    pub fn widen(&mut self, w: Duration) {
        self.window = w;
        self.quiet = w;
        self.confirm_timeout = self.confirm_timeout.max(2 * w);
    }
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
    /// Record uploads running at once (≥ 1).
    pub concurrent_uploads: u8,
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
    /// For a real bus (SocketCAN, socketcand): confirmation timeout 50 ms (10 ms after the bus
    /// fell quiet), Fastscan/probe window 10 ms, SDO timeout 100 ms, heartbeats every 100 ms.
    pub fn real_bus() -> Self {
        CommissionOptions {
            addressing: Addressing::Chain,
            expected_modules: None,
            lss: LssTiming {
                window: Duration::from_millis(10),
                confirm_timeout: Duration::from_millis(50),
                quiet: Duration::from_millis(10),
                retries: 1,
                known: Vec::new(),
                expected: Vec::new(),
            },
            sdo: ClientConfig {
                timeout: Duration::from_millis(100),
                retries: 2,
                blksize: 127,
                crc: true,
            },
            concurrent_uploads: 127,
            heartbeat_period: Some(Duration::from_millis(100)),
            host_heartbeat: None,
            attempts: 2,
            synthesis: SynthesisOptions::default(),
            timeouts: PhaseTimeouts::real_bus(),
            stop: None,
        }
    }

    /// For the in-process simulated bus at 1 Mbit/s (virtual time; the simulated firmware
    /// answers the moment it has received a frame): confirmation timeout 20 ms (a *configure
    /// node-ID* may wait behind a whole block of another module's record upload, 127 segments
    /// ≈ 14 ms; 1 ms after the bus fell quiet), Fastscan/probe window 5 ms, SDO timeout 5 ms.
    pub fn virtual_time() -> Self {
        CommissionOptions {
            lss: LssTiming {
                window: Duration::from_millis(5),
                confirm_timeout: Duration::from_millis(20),
                quiet: Duration::from_millis(1),
                retries: 1,
                known: Vec::new(),
                expected: Vec::new(),
            },
            sdo: ClientConfig {
                timeout: Duration::from_millis(5),
                retries: 2,
                blksize: 127,
                crc: true,
            },
            timeouts: PhaseTimeouts::virtual_time(),
            ..Self::real_bus()
        }
    }

    /// The master's settings.
    fn master_config(&self, total: Duration) -> Config {
        Config {
            lss_timeout: match self.addressing {
                Addressing::Chain => self.lss.confirm_timeout,
                Addressing::Ordered(_) => self.lss.window,
            },
            lss_quiet: self.lss.quiet,
            lss_retries: self.lss.retries,
            sdo: self.sdo,
            // Ordered mode starts every upload at once when the addressing ended; with all of
            // them competing, the highest node-IDs starve behind the lower COB-IDs longer than
            // an SDO timeout of the simulated bus. Two at a time keeps the bus full.
            concurrent_uploads: match self.addressing {
                Addressing::Chain => self.concurrent_uploads.max(1),
                Addressing::Ordered(_) => self.concurrent_uploads.clamp(1, 2),
            },
            total_timeout: total,
            boot_window: self.lss.confirm_timeout,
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
    /// Vendor id (0x1018:1, from the record's identity).
    pub vendor_id: u32,
    /// Product code (0x1018:2, from the record's identity).
    pub product_code: u32,
    /// Revision (0x1018:3, from the record's identity).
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
    /// Bus time from the NMT reset of the successful attempt to the last record in, ms.
    pub last_record_ms: f64,
    /// Frames sent and received by the host in the successful attempt.
    pub frames: u64,
    /// Wall-clock time of the whole call, ms.
    pub wall_ms: f64,
    /// Host CPU time of the successful attempt, ms, excluding time inside the bus backend (which,
    /// for the simulated bus, runs the simulated modules). Synthesis included.
    pub cpu_ms: f64,
    /// Bus time per phase, ms, in order: reset (until the first assignment), addressing (until
    /// the last assignment), upload (until the last record; the uploads run during the
    /// addressing too), synthesis, configure.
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
    /// Retries, fallbacks and un-configure rounds that happened on the way (each names node
    /// and serial where there is one).
    pub notes: Vec<String>,
}

fn ms_u64(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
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
    let mut master: Box<Master<MAX_MODULES>> = Box::default();
    tracing::info!(addressing = ?opts.addressing, "commissioning: start");
    let mut attempt = 0u8;
    loop {
        attempt += 1;
        match attempt_once(bus, opts, &mut master, &mut notes) {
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

/// What the pump's `check` and `on_event` of one commissioning run track.
struct Progress {
    t0: Instant,
    /// (node, bus time of its assignment), in the order assigned.
    assigned: Vec<(NodeId, Instant)>,
    /// Nodes whose record is in.
    records: Vec<NodeId>,
    last_record: Option<Instant>,
    /// SDO retries per node (index = node − 1).
    retries: Vec<u8>,
    notes: Vec<String>,
    /// Ordered mode: the uploads start when the addressing ended (their bound counts from
    /// then); chain mode: each right after its assignment.
    uploads_after_addressing: bool,
    /// When the check first saw the addressing ended.
    addressing_end: std::cell::Cell<Option<Instant>>,
}

impl Progress {
    fn new(t0: Instant) -> Self {
        Progress {
            t0,
            assigned: Vec::with_capacity(16),
            records: Vec::with_capacity(16),
            last_record: None,
            retries: vec![0; MAX_MODULES],
            notes: Vec::new(),
            uploads_after_addressing: false,
            addressing_end: std::cell::Cell::new(None),
        }
    }

    fn on_event(&mut self, m: &Master<MAX_MODULES>, now: Instant, e: &Event) {
        let serial = |n: NodeId| {
            m.serial(n)
                .map_or(String::new(), |s| format!(" (serial {s})"))
        };
        match e {
            Event::Assigned { node } => self.assigned.push((*node, now)),
            Event::Record { node, serial, len } => {
                tracing::debug!(
                    node = node.get(),
                    serial,
                    bytes = len,
                    bus_ms = ms(now - self.t0),
                    "commissioning: record uploaded"
                );
                self.records.push(*node);
                self.last_record = Some(now);
            }
            Event::Retrying { node, index, .. } => {
                if let Some(r) = self.retries.get_mut(usize::from(node.get()) - 1) {
                    *r = r.saturating_add(1);
                }
                let what = if *index == master::RECORD {
                    "record upload".to_string()
                } else {
                    format!("SDO transfer of {index:#06x}")
                };
                self.notes.push(format!(
                    "node {}{}: {what} retried",
                    node.get(),
                    serial(*node)
                ));
            }
            Event::FellBack { node, .. } => self.notes.push(format!(
                "node {}{}: block upload refused, segmented upload used",
                node.get(),
                serial(*node)
            )),
            Event::StaleRound { count } => self.notes.push(format!(
                "{count} module(s) kept a node-ID behind an unconfigured module; un-configure round repeated"
            )),
            _ => {}
        }
    }

    /// The total time bounds of the commissioning phases.
    fn check(
        &self,
        m: &Master<MAX_MODULES>,
        now: Instant,
        tmo: &PhaseTimeouts,
    ) -> Result<(), CommissionError> {
        let bound = |phase: Phase, what: String, limit: Duration| CommissionError::Bus {
            phase,
            source: BusError::Bound {
                what,
                limit_ms: ms_u64(limit),
            },
        };
        if m.is_addressing() {
            let n = u32::try_from(self.assigned.len()).unwrap_or(u32::MAX);
            let limit = tmo.reset + tmo.addressing + tmo.addressing_per_module * n;
            if now - self.t0 > limit {
                let phase = if self.assigned.is_empty() {
                    Phase::Reset
                } else {
                    Phase::Addressing
                };
                return Err(bound(phase, "addressing".into(), limit));
            }
        }
        if !m.is_addressing() && self.addressing_end.get().is_none() {
            self.addressing_end.set(Some(now));
        }
        for (node, at) in &self.assigned {
            let from = if self.uploads_after_addressing {
                match self.addressing_end.get() {
                    Some(t) => t,
                    None => continue,
                }
            } else {
                *at
            };
            if !self.records.contains(node) && now - from > tmo.upload_per_module {
                let serial = m
                    .serial(*node)
                    .map_or(String::new(), |s| format!(" (serial {s})"));
                return Err(bound(
                    Phase::Upload,
                    format!("record upload of node {}{serial}", node.get()),
                    tmo.upload_per_module,
                ));
            }
        }
        Ok(())
    }

    fn phase(&self, m: &Master<MAX_MODULES>) -> Phase {
        if m.is_configuring() {
            Phase::Configure
        } else if !m.is_addressing() {
            Phase::Upload
        } else if self.assigned.is_empty() {
            Phase::Reset
        } else {
            Phase::Addressing
        }
    }
}

fn attempt_once<B: CanBus + ?Sized>(
    bus: &mut B,
    opts: &CommissionOptions,
    m: &mut Master<MAX_MODULES>,
    notes: &mut Vec<String>,
) -> Result<Commissioned, CommissionError> {
    let cpu0 = blocking::thread_cpu();
    let tmo = opts.timeouts;
    let mut pump = Pump::new(bus, opts.stop);
    let t0 = pump.now();
    // The master's own total bound is a backstop behind the phase bounds.
    let modules = match &opts.addressing {
        Addressing::Chain => MAX_MODULES,
        Addressing::Ordered(order) => order.len().max(1),
    };
    let per = u32::try_from(modules).unwrap_or(u32::MAX);
    let total = tmo.reset
        + tmo.addressing
        + (tmo.addressing_per_module + tmo.upload_per_module) * per
        + Duration::from_secs(1);
    let cfg = opts.master_config(total);
    pump.set_windows(&cfg);
    let m0 = pump.master_now();
    match &opts.addressing {
        Addressing::Chain => m.commission(m0, cfg),
        Addressing::Ordered(order) => m.commission_ordered(m0, cfg, order),
    }
    let mut progress = Progress::new(t0);
    progress.uploads_after_addressing = matches!(opts.addressing, Addressing::Ordered(_));
    let progress = std::cell::RefCell::new(progress);
    let r = pump.drive(
        m,
        |m, now| progress.borrow().check(m, now, &tmo),
        |m, now, e| progress.borrow_mut().on_event(m, now, e),
    );
    let mut p = progress.into_inner();
    notes.append(&mut p.notes);
    let count = match r {
        Ok(Event::Commissioned { count }) => count,
        Ok(Event::Failed(e)) => {
            return Err(
                map_error(e, m, &p, &pump.stats, ms_u64(total)).with_timing(pump.diagnosis())
            );
        }
        Ok(_) => return Err(CommissionError::NoModules.with_timing(pump.diagnosis())),
        Err(PumpError::Check(e)) => return Err(e.with_timing(pump.diagnosis())),
        Err(PumpError::Bus(source)) => {
            // Addressing and uploads overlap: a bus failure belongs to the exchange of the last
            // frame sent.
            let sdo = pump
                .stats
                .last_sent
                .as_ref()
                .and_then(|f| f.cob_id())
                .is_some_and(|id| (0x601..=0x67F).contains(&id));
            let phase = if sdo { Phase::Upload } else { p.phase(m) };
            return Err(CommissionError::Bus { phase, source }.with_timing(pump.diagnosis()));
        }
    };
    let end_records = pump.now();
    let first_assigned = p.assigned.first().map_or(t0, |a| a.1);
    let last_assigned = p.assigned.last().map_or(t0, |a| a.1);
    let mut phases: Vec<(String, f64)> = vec![
        ("reset".into(), ms(first_assigned - t0)),
        ("addressing".into(), ms(last_assigned - first_assigned)),
        ("upload".into(), ms(end_records - last_assigned)),
    ];

    // The records, checked by the host.
    let mut modules = Vec::with_capacity(usize::from(count));
    let mut records = Vec::with_capacity(usize::from(count));
    for k in 1..=count {
        let Some(node) = NodeId::new(k) else { break };
        let serial = m.serial(node).unwrap_or(0);
        let bytes = m.record(node).unwrap_or(&[]);
        let rec = record::decode(bytes).map_err(|reason| CommissionError::Record {
            node: k,
            serial,
            len: bytes.len(),
            reason,
        })?;
        let rec = ValidatedRecord::new(rec).map_err(|error| CommissionError::Invalid {
            node: k,
            serial,
            error,
        })?;
        let id = rec.identity;
        modules.push(ModuleInfo {
            node_id: k,
            serial,
            name: rec.name.to_string(),
            kind: rec.kind(),
            record_version: bytes.first().copied().unwrap_or(0),
            vendor_id: id.vendor_id,
            product_code: id.product_code,
            revision: id.revision,
            record_len: bytes.len(),
        });
        records.push(rec);
    }
    check_modules(&modules, opts)?;
    let chain_end = modules.len();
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

    // Synthesis: the bus waits.
    let t_syn = pump.now();
    let model = Model::from_validated(&records, &opts.synthesis)?;
    let records: Vec<ModuleRecord> = records
        .into_iter()
        .map(ValidatedRecord::into_record)
        .collect();
    phases.push(("synthesis".into(), ms(pump.now() - t_syn)));

    // Configuration: the heartbeat objects, only for an accepted model.
    let hb = Heartbeats {
        producer_ms: opts
            .heartbeat_period
            .map(|p| u16::try_from(p.as_millis()).unwrap_or(u16::MAX)),
        consumer: opts
            .host_heartbeat
            .map(|(host, t)| (host, u16::try_from(t.as_millis()).unwrap_or(u16::MAX))),
    };
    let t_cfg = pump.now();
    if hb != Heartbeats::default() {
        m.configure(pump.master_now(), hb);
        let limit = tmo.configure_per_module * u32::from(count);
        let r = pump.drive(
            m,
            |_, now| {
                if now - t_cfg > limit {
                    return Err(CommissionError::Bus {
                        phase: Phase::Configure,
                        source: BusError::Bound {
                            what: "configuration".into(),
                            limit_ms: ms_u64(limit),
                        },
                    });
                }
                Ok(())
            },
            |_, _, _| {},
        );
        match r {
            Ok(Event::Configured { .. }) => {}
            Ok(Event::Failed(e)) => {
                return Err(
                    map_error(e, m, &p, &pump.stats, ms_u64(total)).with_timing(pump.diagnosis())
                );
            }
            Ok(_) => {}
            Err(PumpError::Check(e)) => return Err(e),
            Err(PumpError::Bus(source)) => {
                return Err(CommissionError::Bus {
                    phase: Phase::Configure,
                    source,
                });
            }
        }
    }
    phases.push(("configure".into(), ms(pump.now() - t_cfg)));
    for (phase, bus_ms) in &phases {
        tracing::info!(phase = phase.as_str(), bus_ms, "commissioning: phase done");
    }

    let frames = pump.stats.sent + pump.stats.received;
    let bus_ms = ms(pump.now() - t0);
    let cpu = blocking::thread_cpu()
        .saturating_sub(cpu0)
        .saturating_sub(pump.stats.io_cpu);
    Ok(Commissioned {
        modules,
        records,
        model,
        timing: Timing {
            bus_ms,
            last_record_ms: ms(p.last_record.unwrap_or(end_records) - t0),
            frames,
            wall_ms: 0.0,
            cpu_ms: cpu.as_secs_f64() * 1e3,
            phases,
            attempts: 1,
        },
        notes: Vec::new(),
    })
}

/// The host's checks of the modules found: serials unique, the expected count.
fn check_modules(modules: &[ModuleInfo], opts: &CommissionOptions) -> Result<(), CommissionError> {
    for (i, a) in modules.iter().enumerate() {
        if let Some(b) = modules[..i].iter().find(|b| b.serial == a.serial) {
            return Err(CommissionError::DuplicateSerial {
                serial: a.serial,
                nodes: (b.node_id, a.node_id),
            });
        }
    }
    if let Some(n) = opts.expected_modules
        && modules.len() != n
    {
        let last = modules.last().map(|a| (a.node_id, a.serial));
        return Err(CommissionError::Missing {
            found: modules.len(),
            expected: n,
            last,
        });
    }
    Ok(())
}

/// The master's typed error as a [`CommissionError`] (node, serial, phase).
fn map_error(
    e: master::Error,
    m: &Master<MAX_MODULES>,
    p: &Progress,
    stats: &pump::PumpStats,
    total_ms: u64,
) -> CommissionError {
    use master::Error as E;
    let serial = |n: NodeId| m.serial(n).unwrap_or(0);
    match e {
        E::SeveralEnabled { position, serials } => CommissionError::SeveralEnabled {
            position: position.get(),
            serials,
        },
        E::Sdo {
            node,
            index,
            sub,
            error,
        } => {
            use protocol::sdo::client::ClientError;
            let failure = match error {
                ClientError::ServerAbort(code) => sdo::SdoFailure::Server { code },
                ClientError::LocalAbort(code) => sdo::SdoFailure::Local {
                    code,
                    attempts: p
                        .retries
                        .get(usize::from(node.get()) - 1)
                        .copied()
                        .unwrap_or(0)
                        .saturating_add(1),
                },
            };
            let phase = match index {
                master::PRODUCER_HEARTBEAT | master::CONSUMER_HEARTBEAT => Phase::Configure,
                master::RECORD => Phase::Upload,
                _ if m.is_addressing() => Phase::Addressing,
                _ => Phase::Upload,
            };
            CommissionError::Sdo {
                phase,
                node: node.get(),
                serial: serial(node),
                index,
                sub,
                failure,
            }
        }
        E::BadSerial { node, len } => CommissionError::BadSerial {
            node: node.get(),
            len,
        },
        E::RecordDecode {
            node,
            serial,
            len,
            error,
        } => CommissionError::Record {
            node: node.get(),
            serial,
            len,
            reason: error,
        },
        E::RecordInvalid { node, error } => CommissionError::Invalid {
            node: node.get(),
            serial: serial(node),
            error,
        },
        E::IdentityMismatch {
            node,
            object_serial,
            record_serial,
        } => CommissionError::IdentityMismatch {
            node: node.get(),
            object_serial,
            record_serial,
        },
        E::NoModules if stats.foreign > 0 => CommissionError::NoAnswerBusBusy {
            frames: stats.foreign,
            ids: stats.foreign_ids.clone(),
        },
        E::NoModules | E::NotCommissioned => CommissionError::NoModules,
        E::TooManyModules { capacity } => CommissionError::TooMany { capacity },
        E::Timeout { position, node } => CommissionError::Bus {
            phase: if node.is_some() && position.is_none() {
                Phase::Upload
            } else {
                Phase::Addressing
            },
            source: BusError::Bound {
                what: match (position, node) {
                    (Some(k), _) => format!("commissioning (addressing position {})", k.get()),
                    (None, Some(n)) => format!("commissioning (upload of node {})", n.get()),
                    (None, None) => "commissioning".into(),
                },
                limit_ms: total_ms,
            },
        },
        E::NodeReset { node, serial } => CommissionError::NodeReset {
            node: node.get(),
            serial: serial.unwrap_or(0),
            phase: p.phase(m),
        },
        E::Unreachable {
            position,
            first,
            count,
        } => CommissionError::Unreachable {
            position: position.get(),
            first: first.get(),
            count,
        },
        E::NotInOrder { serial } => CommissionError::NotInOrder { serial },
        E::MissingSerial { serial, .. } => CommissionError::MissingSerials {
            missing: vec![serial],
            found: p.assigned.len(),
        },
        E::DuplicateSerial { serial } => CommissionError::DuplicateSerial {
            serial,
            nodes: (0, 0),
        },
        E::FastscanLost { position } => CommissionError::FastscanLost { position },
        E::Aborted => CommissionError::Bus {
            phase: p.phase(m),
            source: BusError::Interrupted,
        },
    }
}
