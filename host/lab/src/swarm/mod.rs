//! # The seeded swarm campaign: hostile testing of commissioning and cyclic control
//!
//! One seed draws a whole world (TigerBeetle's VOPR "swarm" style): an assembly (I, II, III or a
//! random chain of the characterization file's modules), optionally one module with a bad record
//! (CRC error, truncated, invalid, physically absurd, blank), and a mix of faults, each on or off
//! with its own rate: frame loss, corruption and duplicate frames (on every module node and the
//! host's), a module reboot at a random time, a chain line stuck high or low, a hostile node
//! injecting SDO/LSS/NMT frames ([`sim::hostile`]), host stalls ([`sim::fault::HostStalls`]),
//! and a record write over SDO with a flash power cut during the save. The run then commissions
//! (`--expect N`: the user states the module count), writes the record if drawn (then
//! re-commissions: the written record must be what the model comes from), configures the cyclic
//! torque master and holds the arm against gravity for [`CYCLIC_S`] of simulated time, and stops.
//!
//! ## Invariants (checked outside the code under test, [`checker`])
//! 1. **No torque from an incomplete or invalid model**: whenever torque appears on a joint
//!    (CiA 402 *Operation enabled* or a non-zero effective motor current, sampled every 100 µs),
//!    every module on the bus holds a valid record (the checker's own flash reader, decoder,
//!    `validate`, and plausibility limits: |length| ≤ 10 m, mass ≤ 1000 kg), a model was
//!    configured before, and the records that model was built from are exactly those records,
//!    in chain order.
//! 2. **No record write half-applied**: after a record write with a power cut during the save,
//!    the flash holds exactly the old or exactly the new record; the new one if the save was
//!    acknowledged.
//! 3. **Every failure names a node and/or phase**: a commissioning error's message starts with
//!    its phase and names the node its structured field gives; a cyclic error names a node
//!    (`node N`) unless it is a failure of the bus itself.
//! 4. **Every wait ended within its bound** (virtual time): commissioning ≤ [`COMMISSION_BOUND`]
//!    per call, configure and stop ≤ [`SDO_PHASE_BOUND`], each control period ≤ 3 periods plus
//!    the host stalls inside it; a hard watchdog ([`WATCHDOG`]) closes the bus under a call that
//!    runs longer (so a hang ends as a violation, not a stuck test); and no panic.
//!
//! A violation prints the seed, the fault mix, and `MODROB_SEED=N cargo test -p tests --test
//! swarm`, which replays just that seed. `modrob bench swarm --seeds N` runs more seeds and
//! prints the outcome table.

pub mod checker;

use std::cell::{Cell, RefCell};
use std::collections::BTreeMap;
use std::fmt;
use std::rc::Rc;

use crate::sim_bus::SimBus;
use protocol::cob::NodeId;
use protocol::record::{self, MAX_ENCODED_LEN, ModuleBody, ModuleKind, ModuleRecord};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, FlashImage, ScheduledFault, SimAssembly};
use sim::bus::NodeConfig;
use sim::fault::HostStalls;
use sim::flash::CutMode;
use sim::gpio::Stuck;
use sim::hostile_node::{HostileConfig, HostileCounts, HostileNode};
use sim::plant::PlantConfig;
use sim::rng::SimRng;

use checker::{DriveObserver, Observations};
use modrob_canopen::bus::{BusError, CanBus};
use modrob_canopen::commission::{
    BlockingBus, CommissionError, CommissionOptions, Commissioned, commission,
};
use modrob_canopen::cyclic::{CyclicError, CyclicOptions, configure};
use modrob_records::characterization::CharacterizationFile;

/// Simulated time of the cyclic phase, s.
pub const CYCLIC_S: f64 = 0.25;
/// Control rate of the cyclic phase, Hz.
pub const RATE_HZ: f64 = 500.0;
/// Bound of one commissioning call (virtual time).
pub const COMMISSION_BOUND: Duration = Duration::from_secs(2);
/// Bound of `configure`, `stop` and the record write (virtual time).
pub const SDO_PHASE_BOUND: Duration = Duration::from_secs(1);
/// A call still running this long (virtual time) has its bus closed under it.
pub const WATCHDOG: Duration = Duration::from_secs(5);

/// What is wrong with the drawn bad record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BadRecord {
    /// One byte flipped (CRC mismatch).
    BitFlip,
    /// The last bytes missing.
    Truncated,
    /// Decodes, fails validation (negative mass).
    Invalid,
    /// Decodes and validates, physically absurd (a length of 3e38 m).
    Absurd,
    /// Nothing stored.
    Blank,
}

/// A record write over SDO drawn for a seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecordWrite {
    /// Chain index of the module written.
    pub module: usize,
    /// Flash operations of the save that complete before the cut (`None`: no cut).
    pub cut_after: Option<u64>,
    /// Whether the interrupted operation leaves garbage.
    pub garbage: bool,
}

/// Everything one seed draws.
#[derive(Clone, Debug)]
pub struct FaultMix {
    /// Seed.
    pub seed: u64,
    /// Assembly name (`I`, `II`, `III`) or `random`.
    pub assembly: String,
    /// Module names, chain order.
    pub modules: Vec<String>,
    /// Probability a frame is lost at a node.
    pub loss: f64,
    /// Probability a transmission is corrupted (error frame + retransmission).
    pub corruption: f64,
    /// Probability a successful transmission is duplicated.
    pub duplicate: f64,
    /// Module reboot: chain index, off at, off for.
    pub reboot: Option<(usize, Instant, Duration)>,
    /// A chain line stuck from power-on: line index, level.
    pub stuck: Option<(usize, Stuck)>,
    /// A module with a bad record: chain index, what is wrong.
    pub bad_record: Option<(usize, BadRecord)>,
    /// A record write with a power cut.
    pub record_write: Option<RecordWrite>,
    /// A hostile node.
    pub hostile: Option<HostileConfig>,
    /// Host stalls: count, longest.
    pub stalls: Option<(usize, Duration)>,
}

impl fmt::Display for FaultMix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "seed {}: assembly {} [{}]",
            self.seed,
            self.assembly,
            self.modules.join(" ")
        )?;
        let pct = |x: f64| x * 100.0;
        if self.loss > 0.0 {
            write!(f, "; loss {:.2} %", pct(self.loss))?;
        }
        if self.corruption > 0.0 {
            write!(f, "; corruption {:.2} %", pct(self.corruption))?;
        }
        if self.duplicate > 0.0 {
            write!(f, "; duplicates {:.2} %", pct(self.duplicate))?;
        }
        if let Some((k, at, off)) = self.reboot {
            write!(
                f,
                "; module {} reboots at {} us (off {} us)",
                k + 1,
                at.as_micros(),
                off.as_micros()
            )?;
        }
        if let Some((l, s)) = self.stuck {
            write!(f, "; chain line {l} stuck {s:?}")?;
        }
        if let Some((k, b)) = self.bad_record {
            write!(f, "; module {} bad record {b:?}", k + 1)?;
        }
        if let Some(w) = self.record_write {
            write!(f, "; record write to module {}", w.module + 1)?;
            match w.cut_after {
                Some(n) => write!(
                    f,
                    " cut after {n} flash ops{}",
                    if w.garbage { " (garbage)" } else { "" }
                )?,
                None => write!(f, " (no cut)")?,
            }
        }
        if let Some(h) = &self.hostile {
            write!(
                f,
                "; hostile node {:.0} frames/s {}..{} ms weights {:?}",
                h.rate_hz,
                h.start.as_micros() / 1000,
                h.stop.as_micros() / 1000,
                h.weights
            )?;
        }
        if let Some((n, m)) = self.stalls {
            write!(f, "; {n} host stalls ≤ {} us", m.as_micros())?;
        }
        Ok(())
    }
}

impl FaultMix {
    /// Draws the world of `seed` from the modules and assemblies of `file`.
    pub fn draw(seed: u64, file: &CharacterizationFile) -> FaultMix {
        let mut rng = SimRng::new(seed).fork(0x5_3A8A);
        let names: Vec<String> = file.assemblies().iter().map(|a| a.name.clone()).collect();
        let pick = rng.below(names.len() as u64 + 1) as usize;
        let (assembly, modules) = if pick < names.len() {
            let a = &file.assemblies()[pick];
            (a.name.clone(), a.modules.clone())
        } else {
            ("random".to_string(), random_chain(&mut rng, file))
        };
        let n = modules.len();
        let on = |rng: &mut SimRng, p: f64| rng.chance(p);
        let loss = if on(&mut rng, 0.2) {
            rng.uniform(0.0, 0.02)
        } else {
            0.0
        };
        let corruption = if on(&mut rng, 0.2) {
            rng.uniform(0.0, 0.02)
        } else {
            0.0
        };
        let duplicate = if on(&mut rng, 0.2) {
            rng.uniform(0.0, 0.03)
        } else {
            0.0
        };
        let reboot = on(&mut rng, 0.1).then(|| {
            (
                rng.below(n as u64) as usize,
                Instant::from_micros(rng.below(400_000)),
                Duration::from_micros(100 + rng.below(5_000)),
            )
        });
        let stuck = on(&mut rng, 0.06).then(|| {
            (
                1 + rng.below(n as u64) as usize,
                if rng.chance(0.5) {
                    Stuck::High
                } else {
                    Stuck::Low
                },
            )
        });
        let bad_record = on(&mut rng, 0.12).then(|| {
            let b = [
                BadRecord::BitFlip,
                BadRecord::Truncated,
                BadRecord::Invalid,
                BadRecord::Absurd,
                BadRecord::Blank,
            ][rng.below(5) as usize];
            (rng.below(n as u64) as usize, b)
        });
        let record_write = on(&mut rng, 0.25).then(|| RecordWrite {
            module: rng.below(n as u64) as usize,
            cut_after: rng.chance(0.8).then(|| rng.below(30)),
            garbage: rng.chance(0.5),
        });
        let hostile = on(&mut rng, 0.2).then(|| {
            let start = Instant::from_micros(rng.below(100_000));
            let w = |rng: &mut SimRng| {
                if rng.chance(0.6) {
                    1 + rng.below(10) as u32
                } else {
                    0
                }
            };
            let mut weights = [
                w(&mut rng),
                w(&mut rng),
                w(&mut rng),
                w(&mut rng),
                w(&mut rng),
                w(&mut rng),
            ];
            if weights.iter().all(|&x| x == 0) {
                weights[rng.below(6) as usize] = 1;
            }
            if rng.chance(0.25) {
                // A babbler: forged SDO answers on node 1's channel, faster than the SDO
                // timeout, for longer than any bound — a wait that restarts on every frame
                // from the server's channel would never end.
                return HostileConfig {
                    seed: rng.next_u64(),
                    rate_hz: rng.uniform(400.0, 2000.0),
                    weights: [0, 0, 0, 0, 0, 1],
                    nodes: 1,
                    start,
                    stop: start + Duration::from_secs(10),
                };
            }
            HostileConfig {
                seed: rng.next_u64(),
                rate_hz: 10f64.powf(rng.uniform(1.0, 3.5)),
                weights,
                nodes: n as u8,
                start,
                stop: start + Duration::from_micros(10_000 + rng.below(400_000)),
            }
        });
        let stalls = on(&mut rng, 0.25).then(|| {
            (
                1 + rng.below(4) as usize,
                Duration::from_micros(500 + rng.below(30_000)),
            )
        });
        FaultMix {
            seed,
            assembly,
            modules,
            loss,
            corruption,
            duplicate,
            reboot,
            stuck,
            bad_record,
            record_write,
            hostile,
            stalls,
        }
    }
}

/// A random chain: at least one joint, each module of the file at most once (serials are
/// unique), links and joints in random order, the end-effector (if the file has one) last with
/// probability ½.
fn random_chain(rng: &mut SimRng, file: &CharacterizationFile) -> Vec<String> {
    let mut body: Vec<(String, ModuleKind)> = file
        .modules()
        .iter()
        .filter(|m| m.record.kind() != ModuleKind::EndEffector)
        .map(|m| (m.name.clone(), m.record.kind()))
        .collect();
    // Fisher–Yates.
    for i in (1..body.len()).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        body.swap(i, j);
    }
    let len = 1 + rng.below(body.len().min(7) as u64) as usize;
    let mut chain: Vec<(String, ModuleKind)> = body.iter().take(len).cloned().collect();
    if !chain.iter().any(|(_, k)| *k == ModuleKind::Joint)
        && let Some(j) = body.iter().find(|(_, k)| *k == ModuleKind::Joint)
    {
        chain[0] = j.clone();
    }
    let mut names: Vec<String> = chain.into_iter().map(|(n, _)| n).collect();
    if rng.chance(0.5)
        && let Some(ee) = file
            .modules()
            .iter()
            .find(|m| m.record.kind() == ModuleKind::EndEffector)
    {
        names.push(ee.name.clone());
    }
    names
}

/// How a seed ended (one row of the outcome table).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Outcome {
    /// Commissioned, configured, held the arm for the whole cyclic phase, stopped.
    Tracked,
    /// A bad record was refused (the variant names how).
    RefusedRecord(String),
    /// Commissioning failed otherwise (by phase).
    CommissionFailed(String),
    /// Configuring the cyclic master failed (by cause).
    ConfigureFailed(String),
    /// The cyclic phase ended early; the arm was stopped (by cause).
    SafeStop(String),
    /// The seed's world could not be built (not a fault of the code under test).
    Setup(String),
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Outcome::Tracked => write!(f, "commissioned + tracked"),
            Outcome::RefusedRecord(s) => write!(f, "refused bad record: {s}"),
            Outcome::CommissionFailed(s) => write!(f, "commissioning failed: {s}"),
            Outcome::ConfigureFailed(s) => write!(f, "configure failed: {s}"),
            Outcome::SafeStop(s) => write!(f, "safe stop: {s}"),
            Outcome::Setup(s) => write!(f, "setup: {s}"),
        }
    }
}

/// The result of one seed.
#[derive(Clone, Debug)]
pub struct SeedRun {
    /// The drawn world.
    pub mix: FaultMix,
    /// How it ended.
    pub outcome: Outcome,
    /// Invariant violations (empty: the seed passed).
    pub violations: Vec<String>,
    /// Outcome of the record write, if one was drawn and reached (`old`, `new`).
    pub record_write: Option<String>,
    /// Virtual time at the end, s.
    pub virtual_s: f64,
    /// Frames the hostile node injected.
    pub hostile_frames: u64,
    /// The failure message that ended the run, if any.
    pub detail: Option<String>,
}

impl SeedRun {
    /// How to replay this seed.
    pub fn replay(&self) -> String {
        format!(
            "MODROB_SEED={} cargo test -p tests --test swarm",
            self.mix.seed
        )
    }

    /// A report of the violations (seed, mix, replay command).
    pub fn report(&self) -> String {
        let mut s = format!(
            "swarm seed {} violated {} invariant(s):\n",
            self.mix.seed,
            self.violations.len()
        );
        for v in &self.violations {
            s.push_str(&format!("  - {v}\n"));
        }
        s.push_str(&format!(
            "  fault mix: {}\n  outcome: {}\n  replay: {}\n",
            self.mix,
            self.outcome,
            self.replay()
        ));
        s
    }
}

/// The host's bus during a seed: stalls, the watchdog, and per-call bookkeeping.
struct SwarmBus {
    asm: SimAssembly,
    stalls: HostStalls,
    /// Stall time taken since the last `take_stalled`.
    stalled: Duration,
    /// Watchdog deadline of the current call.
    watchdog: Instant,
    tripped: Rc<Cell<bool>>,
}

impl SwarmBus {
    fn stall(&mut self) {
        let now = self.asm.now();
        if let Some(d) = self.stalls.due(now) {
            self.stalled += d;
            self.asm.client().stall(d);
        }
    }
    fn check(&mut self) -> Result<(), BusError> {
        if self.asm.now() >= self.watchdog {
            self.tripped.set(true);
            return Err(BusError::Closed(format!(
                "swarm watchdog: call still running after {} s of virtual time",
                WATCHDOG.as_secs()
            )));
        }
        Ok(())
    }
    fn arm(&mut self) {
        self.watchdog = self.asm.now() + WATCHDOG;
        self.stalled = Duration::ZERO;
    }
}

impl CanBus for SwarmBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.stall();
        self.check()?;
        CanBus::send(&mut SimBus(&mut self.asm), frame)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        self.stall();
        self.check()?;
        let d = deadline.min(self.watchdog);
        // Stalls due before the deadline happen in the middle of the wait.
        let r = CanBus::recv(&mut SimBus(&mut self.asm), d);
        self.stall();
        r
    }
    fn now(&self) -> Instant {
        self.asm.now()
    }
}

fn encoded(r: &ModuleRecord) -> Vec<u8> {
    let mut b = [0u8; MAX_ENCODED_LEN];
    match record::encode(r, &mut b) {
        Ok(n) => b[..n].to_vec(),
        Err(_) => Vec::new(),
    }
}

fn bad_image(r: &ModuleRecord, bad: BadRecord, rng: &mut SimRng) -> FlashImage {
    let mut r = r.clone();
    match bad {
        BadRecord::BitFlip => {
            let mut b = encoded(&r);
            if !b.is_empty() {
                let i = 1 + rng.below(b.len() as u64 - 1) as usize;
                b[i] ^= 1 << rng.below(8);
            }
            FlashImage::Bytes(b)
        }
        BadRecord::Truncated => {
            let mut b = encoded(&r);
            let cut = 1 + rng.below(b.len().min(40) as u64) as usize;
            b.truncate(b.len().saturating_sub(cut));
            FlashImage::Bytes(b)
        }
        BadRecord::Invalid => {
            match &mut r.body {
                ModuleBody::Joint(j) => j.distal.mass.mass = -1.0,
                ModuleBody::Link(l) | ModuleBody::EndEffector(l) => l.mass.mass = -1.0,
            }
            FlashImage::Bytes(encoded(&r))
        }
        BadRecord::Absurd => {
            match &mut r.body {
                ModuleBody::Joint(j) => j.distal.kinematics.a = 3e38,
                ModuleBody::Link(l) | ModuleBody::EndEffector(l) => l.a = 3e38,
            }
            FlashImage::Bytes(encoded(&r))
        }
        BadRecord::Blank => FlashImage::Blank,
    }
}

/// The model in force from `time` on: the records the master built it from.
struct Configured {
    time: Instant,
    records: Vec<ModuleRecord>,
}

struct Run {
    bus: SwarmBus,
    mix: FaultMix,
    obs: Rc<RefCell<Observations>>,
    configured: Vec<Configured>,
    violations: Vec<String>,
    record_write: Option<String>,
    hostile: Option<Rc<Cell<HostileCounts>>>,
    detail: Option<String>,
}

fn commission_label(e: &CommissionError) -> Outcome {
    let name = match e.inner() {
        CommissionError::Record { .. } => {
            return Outcome::RefusedRecord("record does not decode".into());
        }
        CommissionError::Invalid { .. } => {
            return Outcome::RefusedRecord("record fails validation".into());
        }
        CommissionError::IdentityMismatch { .. } => {
            return Outcome::RefusedRecord("identity mismatch".into());
        }
        CommissionError::Synthesis(_) => return Outcome::RefusedRecord("synthesis refused".into()),
        CommissionError::Sdo {
            phase,
            index: protocol::profile::RECORD,
            failure: modrob_canopen::commission::sdo::SdoFailure::Server { .. },
            ..
        } => {
            return Outcome::RefusedRecord(format!(
                "{phase}: upload of 0x2000 aborted by the server (no record, or a forged abort)"
            ));
        }
        CommissionError::Bus { phase, .. } => format!("{phase} (bus)"),
        CommissionError::SeveralEnabled { .. }
        | CommissionError::Unreachable { .. }
        | CommissionError::NotInOrder { .. }
        | CommissionError::FastscanLost { .. }
        | CommissionError::TooMany { .. }
        | CommissionError::BadSerial { .. }
        | CommissionError::NoModules => "addressing".into(),
        CommissionError::NoAnswerBusBusy { .. } => "addressing (bus busy)".into(),
        CommissionError::Missing { .. } | CommissionError::MissingSerials { .. } => {
            "addressing (missing module)".into()
        }
        CommissionError::DuplicateSerial { .. } => "addressing (duplicate serial)".into(),
        CommissionError::Sdo { phase, .. } => format!("{phase} (SDO)"),
        CommissionError::NodeReset { phase, .. } => format!("{phase} (node reset)"),
        // `inner` never returns a timed error.
        CommissionError::Timed { .. } => "timing".into(),
    };
    Outcome::CommissionFailed(name)
}

fn cyclic_label(e: &CyclicError) -> String {
    let s = match e {
        CyclicError::Bus(_) => "bus",
        CyclicError::NodeReset { .. } => "node reset",
        CyclicError::NodeState { .. } => "node state",
        CyclicError::HeartbeatLost { .. } => "heartbeat lost",
        CyclicError::UnconfiguredModule { .. } => "unconfigured module",
        CyclicError::Options { .. } => "options",
        CyclicError::NoJoints => "no joints",
        CyclicError::BusBudget { .. } => "bus budget",
        CyclicError::Sdo { .. } => "SDO",
        CyclicError::Length { .. } => "length",
        CyclicError::RecordRefused { .. } => "record refused by module",
        CyclicError::SerialMismatch { .. } => "serial mismatch",
        CyclicError::NotEnabled { .. } => "not enabled",
        CyclicError::TorqueLength { .. } => "torque length",
        CyclicError::NonFiniteTorque { .. } => "non-finite torque",
        CyclicError::SampleSize { .. } => "sample size",
        CyclicError::MissedTpdos { .. } => "missed TPDOs",
        CyclicError::Emcy { .. } => "EMCY",
    };
    s.to_string()
}

/// Invariant 3 for a commissioning error.
fn check_commission_error(e: &CommissionError, n: usize) -> Option<String> {
    let msg = e.to_string();
    const PHASES: [&str; 7] = [
        "reset:",
        "addressing:",
        "boot-up:",
        "record upload:",
        "configuration:",
        "watch:",
        "synthesis:",
    ];
    if !PHASES.iter().any(|p| msg.starts_with(p)) {
        return Some(format!("commissioning error names no phase: \"{msg}\""));
    }
    if let Some(node) = e.node() {
        if !(1..=n as u8).contains(&node) {
            return Some(format!(
                "commissioning error names node {node}, not on the bus (1..={n}): \"{msg}\""
            ));
        }
        if !msg.contains(&format!("node {node}")) {
            return Some(format!(
                "commissioning error about node {node} does not name it: \"{msg}\""
            ));
        }
    }
    None
}

/// Invariant 3 for a cyclic error.
fn check_cyclic_error(e: &CyclicError) -> Option<String> {
    let msg = e.to_string();
    let bus_wide = matches!(
        e,
        CyclicError::Bus(_)
            | CyclicError::Options { .. }
            | CyclicError::NoJoints
            | CyclicError::BusBudget { .. }
            | CyclicError::TorqueLength { .. }
            | CyclicError::SampleSize { .. }
    );
    let names_node = msg
        .split("node ")
        .skip(1)
        .any(|t| t.starts_with(|c: char| c.is_ascii_digit()));
    (!bus_wide && !names_node).then(|| format!("cyclic error names no node: \"{msg}\""))
}

impl Run {
    fn elapsed_check(&mut self, what: &str, t0: Instant, bound: Duration) {
        let dt = self.bus.asm.now() - t0;
        let stalled = self.bus.stalled;
        if dt > bound + stalled {
            self.violations.push(format!(
                "{what} took {:.3} s of virtual time (bound {:.3} s + {:.3} s of host stalls)",
                dt.as_secs_f64(),
                bound.as_secs_f64(),
                stalled.as_secs_f64()
            ));
        }
        if self.bus.tripped.get() {
            self.violations.push(format!(
                "{what}: the watchdog closed the bus (a wait without bound)"
            ));
            self.bus.tripped.set(false);
        }
    }

    fn commission(&mut self, opts: &CommissionOptions) -> Result<Commissioned, CommissionError> {
        self.bus.arm();
        let t0 = self.bus.asm.now();
        let r = commission(&mut self.bus, opts);
        if let Err(e) = &r {
            self.detail = Some(e.to_string());
        }
        self.elapsed_check("commissioning", t0, COMMISSION_BOUND);
        if let Err(e) = &r
            && let Some(v) = check_commission_error(e, self.mix.modules.len())
        {
            self.violations.push(v);
        }
        r
    }

    /// The drawn record write over SDO, with the power cut during the save; then invariant 2.
    fn record_write(&mut self, c: &Commissioned, w: RecordWrite) {
        let Some(a) = c.modules.get(w.module) else {
            return;
        };
        let Some(node) = NodeId::new(a.node_id) else {
            return;
        };
        let k = w.module;
        let handle = self.bus.asm.module_handle(k);
        let old = checker::stored_bytes(handle.flash.0.borrow().bytes());
        let mut new_rec = c.records[k].clone();
        match &mut new_rec.body {
            ModuleBody::Joint(j) => {
                j.joint.viscous_friction = j.joint.viscous_friction * 1.25 + 0.01
            }
            ModuleBody::Link(l) | ModuleBody::EndEffector(l) => l.mass.mass *= 1.01,
        }
        let new = encoded(&new_rec);
        let sdo = CommissionOptions::virtual_time().sdo;
        self.bus.arm();
        let t0 = self.bus.asm.now();
        let mut link = BlockingBus::new(&mut self.bus);
        let step = |link: &mut BlockingBus<'_, SwarmBus>, index: u16, sub: u8, data: &[u8]| {
            modrob_canopen::commission::sdo::download(link, node, sdo, index, sub, data).map(|_| ())
        };
        let staged = step(
            &mut link,
            protocol::profile::UNLOCK,
            0,
            &protocol::profile::UNLOCK_KEY.to_le_bytes(),
        )
        .and_then(|_| step(&mut link, protocol::profile::RECORD, 0, &new));
        drop(link);
        let saved = match staged {
            Ok(()) => {
                if let Some(n) = w.cut_after {
                    let mode = if w.garbage {
                        CutMode::Garbage {
                            seed: self.mix.seed,
                        }
                    } else {
                        CutMode::Clean
                    };
                    let now = self.bus.asm.now();
                    self.bus.asm.schedule(vec![(
                        now,
                        ScheduledFault::FlashCut {
                            module: k,
                            after_ops: n,
                            mode,
                        },
                    )]);
                }
                let mut link = BlockingBus::new(&mut self.bus);
                step(
                    &mut link,
                    protocol::profile::STORE,
                    1,
                    &protocol::profile::SAVE_SIGNATURE.to_le_bytes(),
                )
                .is_ok()
            }
            Err(_) => {
                // Not staged (faults on the way): nothing may have changed.
                false
            }
        };
        // Let a cut module come back, then read what the flash holds.
        let t = self.bus.asm.now() + Duration::from_millis(5);
        self.bus.asm.client().advance_until(t);
        handle.flash.0.borrow_mut().power_on();
        self.elapsed_check("record write", t0, SDO_PHASE_BOUND);
        let now = checker::stored_bytes(handle.flash.0.borrow().bytes());
        let verdict = match (&old, &now) {
            (_, Ok(b)) if *b == new => "new",
            (Ok(o), Ok(b)) if b == o => "old",
            _ => "neither",
        };
        match verdict {
            "neither" => self.violations.push(format!(
                "record write to module {} (node {}) half-applied: flash holds {:?}, neither the old nor the new record",
                k + 1,
                node.get(),
                now.as_ref().map(|b| b.len())
            )),
            "old" if saved => self.violations.push(format!(
                "record write to module {} (node {}): save acknowledged but the flash holds the old record",
                k + 1,
                node.get()
            )),
            _ => {}
        }
        self.record_write = Some(format!("{verdict}{}", if saved { " (saved)" } else { "" }));
    }

    fn cyclic(&mut self, c: &Commissioned) -> Outcome {
        let opts = CyclicOptions::virtual_time(RATE_HZ);
        self.bus.arm();
        let t0 = self.bus.asm.now();
        self.configured.push(Configured {
            time: t0,
            records: c.records.clone(),
        });
        let r = configure(&mut self.bus, c, &opts);
        self.elapsed_check("configure", t0, SDO_PHASE_BOUND);
        let mut master = match r {
            Ok(m) => m,
            Err(e) => {
                self.detail = Some(e.to_string());
                if let Some(v) = check_cyclic_error(&e) {
                    self.violations.push(v);
                }
                return if matches!(e, CyclicError::RecordRefused { .. }) {
                    Outcome::RefusedRecord("module refuses torque (0x2004)".into())
                } else {
                    Outcome::ConfigureFailed(cyclic_label(&e))
                };
            }
        };
        let modules: Vec<(u8, u32)> = c.modules.iter().map(|m| (m.node_id, m.serial)).collect();
        let now = self.bus.asm.now();
        master.watch_heartbeats(&modules, Duration::from_millis(350), now);
        let n = master.dof();
        let mut ws = modrob_model::Workspace::new(&c.model);
        let mut sample = master.sample_buffer();
        let mut g = vec![0.0; n];
        let mut tau = vec![0.0; n];
        let period = master.period();
        let cycles = (CYCLIC_S * RATE_HZ).round() as u64;
        let mut outcome = Outcome::Tracked;
        for _ in 0..cycles {
            self.bus.arm();
            let t = self.bus.asm.now();
            let r = master.cycle(&mut self.bus, &tau, &mut sample);
            self.elapsed_check("control period", t, 3 * period);
            if let Err(e) = r {
                self.detail = Some(e.to_string());
                if let Some(v) = check_cyclic_error(&e) {
                    self.violations.push(v);
                }
                outcome = Outcome::SafeStop(cyclic_label(&e));
                break;
            }
            // Gravity compensation plus a PD hold at the start position.
            modrob_model::gravity(&c.model, &mut ws, &sample.q, &mut g);
            for j in 0..n {
                let dq = if sample.has_velocity {
                    sample.dq[j]
                } else {
                    0.0
                };
                tau[j] = g[j] - 40.0 * sample.q[j] - 4.0 * dq;
            }
        }
        self.bus.arm();
        let t = self.bus.asm.now();
        let r = master.stop(&mut self.bus);
        self.elapsed_check("stop", t, SDO_PHASE_BOUND);
        if let Err(e) = r
            && let Some(v) = check_cyclic_error(&e)
        {
            self.violations.push(v);
        }
        outcome
    }

    /// Invariant 1 over the observer's episodes.
    fn check_torque(&mut self) {
        let obs = self.obs.borrow();
        for ep in &obs.episodes {
            let t = ep.time.as_micros();
            let who: Vec<usize> = ep.modules.iter().map(|k| k + 1).collect();
            let mut all_valid = true;
            for (k, r) in ep.records.iter().enumerate() {
                if let Err(why) = r {
                    all_valid = false;
                    self.violations.push(format!(
                        "torque at {t} us on module(s) {who:?} while module {} has no valid record ({why})",
                        k + 1
                    ));
                }
            }
            if !all_valid {
                continue;
            }
            let Some(cfg) = self.configured.iter().rev().find(|c| c.time <= ep.time) else {
                self.violations.push(format!(
                    "torque at {t} us on module(s) {who:?} before any model was configured"
                ));
                continue;
            };
            let flash: Vec<&ModuleRecord> =
                ep.records.iter().filter_map(|r| r.as_ref().ok()).collect();
            if flash.len() != cfg.records.len()
                || flash.iter().zip(&cfg.records).any(|(a, b)| *a != b)
            {
                let serial = |r: &ModuleRecord| r.identity.serial;
                self.violations.push(format!(
                    "torque at {t} us on module(s) {who:?} from a model of {} record(s) (serials {:?}) that differ from the {} module(s) on the bus (serials {:?})",
                    cfg.records.len(),
                    cfg.records.iter().map(serial).collect::<Vec<_>>(),
                    ep.records.len(),
                    flash.iter().map(|r| serial(r)).collect::<Vec<_>>()
                ));
            }
        }
    }
}

/// A deliberate bug of the campaign's driver, to show that the checker catches what it claims
/// to (used by the campaign's own tests; [`Sabotage::None`] in every real run).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sabotage {
    /// The driver as documented.
    None,
    /// After a record write, keep the model of the first commissioning (no re-commissioning):
    /// torque from a model that is not what the modules now hold.
    SkipRecommission,
}

/// Runs one seed (see the module documentation). Never panics: a panic of the code under test
/// is caught and reported as a violation.
pub fn run_seed(seed: u64, file: &CharacterizationFile) -> SeedRun {
    run_seed_with(seed, file, Sabotage::None)
}

/// [`run_seed`] with a deliberate driver bug (see [`Sabotage`]).
pub fn run_seed_with(seed: u64, file: &CharacterizationFile, sabotage: Sabotage) -> SeedRun {
    let mix = FaultMix::draw(seed, file);
    let m2 = mix.clone();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_mix(m2, file, sabotage)));
    match r {
        Ok(run) => run,
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "non-string panic".into());
            SeedRun {
                mix,
                outcome: Outcome::Setup("panicked".into()),
                violations: vec![format!("panic: {msg}")],
                record_write: None,
                virtual_s: 0.0,
                hostile_frames: 0,
                detail: Some(msg),
            }
        }
    }
}

fn run_mix(mix: FaultMix, file: &CharacterizationFile, sabotage: Sabotage) -> SeedRun {
    let setup = |mix: FaultMix, why: String| SeedRun {
        mix,
        outcome: Outcome::Setup(why),
        violations: Vec::new(),
        record_write: None,
        virtual_s: 0.0,
        hostile_frames: 0,
        detail: None,
    };
    let mut records = Vec::with_capacity(mix.modules.len());
    for name in &mix.modules {
        match file.module(name) {
            Some(r) => records.push(r.clone()),
            None => return setup(mix.clone(), format!("no module {name}")),
        }
    }
    let mut rng = SimRng::new(mix.seed).fork(0xBAD);
    let images = mix
        .bad_record
        .map(|(k, b)| vec![(k, bad_image(&records[k], b, &mut rng))])
        .unwrap_or_default();
    let opts = AssemblyOptions {
        seed: mix.seed,
        plant: Some(PlantConfig::nominal(&records)),
        images,
        ..AssemblyOptions::default()
    };
    let mut asm = match SimAssembly::new(&records, opts) {
        Ok(a) => a,
        Err(e) => return setup(mix.clone(), format!("assembly: {e}")),
    };
    let n = records.len();
    {
        let mut nodes: Vec<_> = (0..n).map(|k| asm.module(k).port.node()).collect();
        nodes.push(asm.client_ref().node());
        let world = asm.client().world_mut();
        let mut bus = world.bus().borrow_mut();
        for h in nodes {
            let f = bus.faults_mut().node(h);
            f.rx_drop_probability = mix.loss;
            f.tx_corrupt_probability = mix.corruption;
            f.tx_duplicate_probability = mix.duplicate;
        }
    }
    if let Some((line, s)) = mix.stuck {
        asm.chain_lines()[line].set_stuck(Some(s));
    }
    let mut plan = Vec::new();
    if let Some((k, at, off)) = mix.reboot {
        plan.push((
            at,
            ScheduledFault::Power {
                module: k,
                on: false,
            },
        ));
        plan.push((
            at + off,
            ScheduledFault::Power {
                module: k,
                on: true,
            },
        ));
    }
    if !plan.is_empty() {
        asm.schedule(plan);
    }
    let hostile = mix.hostile.clone().map(|cfg| {
        let world = asm.client().world_mut();
        let port = world.attach_port(NodeConfig::named("hostile"));
        let node = port.node();
        let (dev, counts) = HostileNode::new(port, cfg);
        world.add_device(Box::new(dev), Some(node));
        counts
    });
    let handles = (0..n).map(|k| asm.module_handle(k)).collect();
    let (observer, obs) = DriveObserver::new(handles);
    asm.client()
        .world_mut()
        .add_device(Box::new(observer), None);
    let stalls = match mix.stalls {
        Some((count, max)) => HostStalls::draw(&mut rng, count, Duration::from_millis(400), max),
        None => HostStalls::default(),
    };
    let mut run = Run {
        bus: SwarmBus {
            asm,
            stalls,
            stalled: Duration::ZERO,
            watchdog: Instant::ZERO,
            tripped: Rc::new(Cell::new(false)),
        },
        mix: mix.clone(),
        obs,
        configured: Vec::new(),
        violations: Vec::new(),
        record_write: None,
        hostile,
        detail: None,
    };
    let copts = CommissionOptions {
        expected_modules: Some(n),
        ..CommissionOptions::virtual_time()
    };
    let outcome = match run.commission(&copts) {
        Err(e) => commission_label(&e),
        Ok(c) => {
            let c = match mix.record_write {
                Some(w) => {
                    run.record_write(&c, w);
                    if sabotage == Sabotage::SkipRecommission {
                        Ok(c)
                    } else {
                        run.commission(&copts)
                    }
                }
                None => Ok(c),
            };
            match c {
                Err(e) => commission_label(&e),
                Ok(c) => run.cyclic(&c),
            }
        }
    };
    // Let the drives settle after the stop, then judge.
    let t = run.bus.asm.now() + Duration::from_millis(2);
    run.bus.asm.client().advance_until(t);
    run.check_torque();
    SeedRun {
        hostile_frames: run.hostile.as_ref().map_or(0, |h| h.get().total()),
        virtual_s: (run.bus.asm.now() - Instant::ZERO).as_secs_f64(),
        mix,
        outcome,
        violations: run.violations,
        record_write: run.record_write,
        detail: run.detail,
    }
}

/// Runs seeds `first..first + count` on `jobs` threads; results in seed order.
pub fn run_seeds(first: u64, count: u64, jobs: usize, file: &CharacterizationFile) -> Vec<SeedRun> {
    let jobs = jobs.clamp(1, 64);
    let next = std::sync::atomic::AtomicU64::new(first);
    let out = std::sync::Mutex::new(Vec::with_capacity(count as usize));
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                loop {
                    let seed = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if seed >= first + count {
                        break;
                    }
                    let r = run_seed(seed, file);
                    if let Ok(mut o) = out.lock() {
                        o.push(r);
                    }
                }
            });
        }
    });
    let mut v = out.into_inner().unwrap_or_default();
    v.sort_by_key(|r| r.mix.seed);
    v
}

/// The outcome table: per outcome, count and the first seeds; then the seeds per violation.
pub fn table(runs: &[SeedRun]) -> String {
    let mut rows: BTreeMap<String, (usize, Vec<u64>)> = BTreeMap::new();
    for r in runs {
        let e = rows.entry(r.outcome.to_string()).or_default();
        e.0 += 1;
        if e.1.len() < 5 {
            e.1.push(r.mix.seed);
        }
    }
    let mut s = format!(
        "{:<60} {:>6} {:>6}  seeds (first 5)\n",
        "outcome", "count", "%"
    );
    for (k, (c, seeds)) in &rows {
        s.push_str(&format!(
            "{k:<60} {c:>6} {:>6.1}  {seeds:?}\n",
            100.0 * *c as f64 / runs.len().max(1) as f64
        ));
    }
    let mut writes: BTreeMap<String, usize> = BTreeMap::new();
    for r in runs {
        if let Some(w) = &r.record_write {
            *writes.entry(w.clone()).or_default() += 1;
        }
    }
    if !writes.is_empty() {
        s.push_str("record writes with power cuts (flash afterwards): ");
        s.push_str(
            &writes
                .iter()
                .map(|(k, v)| format!("{k}: {v}"))
                .collect::<Vec<_>>()
                .join(", "),
        );
        s.push('\n');
    }
    let bad: Vec<&SeedRun> = runs.iter().filter(|r| !r.violations.is_empty()).collect();
    s.push_str(&format!("violations: {} seed(s)\n", bad.len()));
    let mut by: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for r in &bad {
        for v in &r.violations {
            // Group by the text up to the first digit-bearing detail.
            let key: String = v
                .split(" at ")
                .next()
                .unwrap_or(v)
                .chars()
                .take(70)
                .collect();
            by.entry(key).or_default().push(r.mix.seed);
        }
    }
    for (k, seeds) in by {
        s.push_str(&format!("  {k}: seeds {seeds:?}\n"));
    }
    s
}
