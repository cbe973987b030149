//! The bus-cycle process loop (`modrob bus`): paces the arm side against absolute deadlines,
//! gates the controller's commands ([`CommandGate`]), publishes state and status, watches for a
//! dead controller node.
//!
//! Cycle k (nominal start `t₀ + k·T`, `CLOCK_MONOTONIC`):
//! 1. sleep (or spin) until the start; release an owner whose node is gone; handle claim and
//!    enable requests ([`super::owner`]); take the newest command of the owner's publisher
//!    (samples of any other publisher are dropped and counted);
//! 2. the gate decides apply / hold / brake for the command answering state k−1;
//! 3. the arm side actuates and advances one period, the state k is sampled;
//! 4. publish state k (reply by `t₀ + (k+1)·T`), notify the wake event;
//! 5. while running, the sampled state is checked against the records' joint limits
//!    ([`LimitMonitor`]): a joint beyond one safe-stops the arm (braked from the next cycle on;
//!    state k is already published as `safe-stop`);
//! 6. events (enable, safe stop, limit, dead controller, owner granted/released, foreign
//!    command, refused request) update the status service and print one JSON line on stdout
//!    (event path only; the steady cycle allocates nothing).
//!
//! A start more than one period late skips the missed grid slots (counted as overruns) rather
//! than bursting to catch up.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::anyhow;
use iceoryx2::port::update_connections::UpdateConnections;
use serde::Serialize;

use super::arm_side::ArmSide;
use super::clock::{self, Pacing};
use super::gate::{Actuation, CommandGate};
use super::histogram::Histogram;
use super::limits::{LimitMonitor, LimitViolation};
use super::owner::{Claim, Claimant, Ownership, Source};
use super::payload::{
    ArmEvent, ArmHealth, ArmModel, ArmState, ArmStatus, JointState, MAX_JOINTS, OwnerRequest,
    REQUEST_CLAIM, REQUEST_ENABLE, TorqueCommand, controller_name, join_id, split_id,
};
use super::services::{self, BusPorts, DeadNode, Liveness};

/// Options of [`run_bus`].
#[derive(Clone, Debug)]
pub struct BusOptions {
    /// Arm name (service names).
    pub arm: String,
    /// Assembly name (status).
    pub assembly: String,
    /// The records of the assembly, base first (published on the model service; their
    /// [`super::model_hash`] goes into the status).
    pub records: Vec<protocol::record::ModuleRecord>,
    /// Cycle rate, Hz.
    pub rate_hz: u32,
    /// Consecutive missed commands that trigger safe stop (≥ 1).
    pub max_missed: u32,
    /// Stop after this many cycles in total.
    pub max_cycles: Option<u64>,
    /// Stop after this many running cycles (the bench).
    pub max_running_cycles: Option<u64>,
    /// Sleep or spin until each deadline.
    pub pacing: Pacing,
    /// Period of the dead-node watch thread, ms.
    pub watchdog_ms: u64,
    /// Enable the arm at start without a request (for unattended runs).
    pub auto_enable: bool,
    /// Print the event lines on stderr instead of stdout (the bench keeps stdout for figures).
    pub events_to_stderr: bool,
    /// Check the joint limits of the records every running cycle ([`LimitMonitor`]); `false`
    /// only to show the module firmware's own enforcement (`modrob bus --no-limit-check`).
    pub limit_check: bool,
}

/// Timing and gate figures of a run.
#[derive(Clone, Debug, Serialize)]
pub struct BusReport {
    /// Cycle rate, Hz.
    pub rate_hz: u32,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles run while the arm was running.
    pub running_cycles: u64,
    /// Running cycles without a fresh command by the deadline.
    pub deadline_misses: u64,
    /// Grid slots skipped because a cycle started more than one period late.
    pub overruns: u64,
    /// Commands refused for a wrong joint count or non-finite torque.
    pub invalid_commands: u64,
    /// Command samples dropped because their publisher was not the owner's.
    pub foreign_commands: u64,
    /// Claims and enable requests refused (another live owner, not the owner, unverifiable).
    pub refused_requests: u64,
    /// Safe stops.
    pub safe_stops: u64,
    /// State publish → command sent, µs, over every command answering the last state (late
    /// ones included): p50, p99, p99.9, max.
    #[serde(serialize_with = "super::histogram::named::p50_p99_p999_max")]
    pub round_trip_us: [f64; 4],
    /// |actual period − T|, µs: p50, p99, max.
    #[serde(serialize_with = "super::histogram::named::p50_p99_max")]
    pub period_jitter_us: [f64; 3],
    /// Controller's compute time per command, ns: p50, p99.
    #[serde(serialize_with = "super::histogram::named::p50_p99")]
    pub control_ns: [u64; 2],
    /// Time the arm side took per cycle (actuate, advance or SYNC + TPDO collection), µs:
    /// p50, p99, max.
    #[serde(serialize_with = "super::histogram::named::p50_p99_max")]
    pub arm_us: [f64; 3],
    /// Final arm state.
    pub final_state: &'static str,
}

struct Stats {
    arm: Histogram,
    rtt: Histogram,
    jitter: Histogram,
    control: Histogram,
}

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, Ordering::Relaxed);
}

/// Set by SIGINT/SIGTERM once [`install_signal_handlers`] ran.
pub static SIGNALLED: AtomicBool = AtomicBool::new(false);

/// Routes SIGINT and SIGTERM to [`SIGNALLED`] (the loops then stop cleanly: brake, status
/// `shutdown`, node dropped).
pub fn install_signal_handlers() {
    let handler = on_signal as extern "C" fn(libc::c_int);
    // SAFETY: the handler only stores to an atomic (async-signal-safe).
    unsafe {
        libc::signal(libc::SIGINT, handler as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as libc::sighandler_t);
    }
}

/// A JSON number, `null` when not finite.
fn json_num<T: Into<f64> + std::fmt::Display + Copy>(x: T) -> String {
    let x64: f64 = x.into();
    if x64.is_finite() {
        x.to_string()
    } else {
        "null".to_string()
    }
}

fn print_event(to_stderr: bool, arm: &str, cycle: u64, event: ArmEvent, extra: &str) {
    let reason = event
        .reason()
        .map(|r| format!(",\"reason\":\"{r}\""))
        .unwrap_or_default();
    let line = format!(
        "{{\"arm\":\"{arm}\",\"event\":\"{}\",\"cycle\":{cycle}{reason}{extra}}}",
        event.name()
    );
    match event {
        ArmEvent::SafeStopAbsent
        | ArmEvent::SafeStopStale
        | ArmEvent::SafeStopLate
        | ArmEvent::SafeStopLimit
        | ArmEvent::ControllerDead
        | ArmEvent::ArmFault => {
            tracing::warn!(
                arm,
                cycle,
                event = event.name(),
                reason = event.reason(),
                "arm event"
            )
        }
        _ => tracing::info!(arm, cycle, event = event.name(), "arm event"),
    }
    if to_stderr {
        crate::errln!("{line}");
    } else {
        crate::outln!("{line}");
    }
}

/// The bus-cycle process's iceoryx2 node and ports, opened before the arm side exists: a CAN
/// arm is commissioned and its drives configured after this, so nothing slow (node creation,
/// dead-node cleanup, service setup: tens of ms) lies between the configuration and the first
/// cycle — the modules would otherwise miss the host heartbeat (EMCY 0x8130).
pub struct BusService {
    arm: String,
    // Field order = drop order: the ports before their node.
    ports: BusPorts,
    /// Kept alive for the ports (dropping the node ends the bus process's presence).
    _node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
}

impl BusService {
    /// Creates the node of `arm`'s bus process (cleaning up dead nodes), refuses a second bus
    /// process for the same arm, opens the ports.
    pub fn open(arm: &str) -> anyhow::Result<BusService> {
        services::validate_arm_name(arm)?;
        services::quiet_iceoryx_log();
        let (node, cleaned) = services::create_node(&services::bus_node_name(arm))?;
        if cleaned > 0 {
            crate::errln!("bus: removed the resources of {cleaned} dead iceoryx2 node(s)");
        }
        // iceoryx2 allows two nodes of one name: refuse a second bus process for this arm.
        if services::alive_count(&services::bus_node_name(arm))? > 1 {
            anyhow::bail!(
                "another bus-cycle process for arm {arm:?} is running (node {:?}); one arm, one bus",
                services::bus_node_name(arm)
            );
        }
        let ports = BusPorts::open(&node, arm)?;
        Ok(BusService {
            arm: arm.to_string(),
            _node: node,
            ports,
        })
    }
}

/// What the dead-node watch thread shares with the cycle: the owner to watch (written on the
/// event path), the generation it found gone, and a scan counter pair so a claim can wait for a
/// scan that started after it arrived.
#[derive(Default)]
struct OwnerWatch {
    /// (generation, node id) of the owner to watch.
    watched: Mutex<Option<(u64, u128)>>,
    /// Generation of an owner whose node was found dead or gone (0 = none).
    gone_generation: AtomicU64,
    /// Whether that node was dead (else it exited cleanly).
    gone_dead: AtomicBool,
    /// Scans started / completed.
    started: AtomicU64,
    done: AtomicU64,
    /// Ask for a scan now.
    check_now: AtomicBool,
}

/// Verifies a claim with iceoryx2's registries: the claim's publisher → its node → the node's
/// pid; the named command publisher must belong to the same node. Event path; the error is a
/// plain value (no allocation).
fn verify_claim(
    ports: &BusPorts,
    origin: u128,
    req: &OwnerRequest,
) -> Result<Claimant, ClaimError> {
    let (node, pid) = services::publisher_node_pid(&ports.owner_service, origin)
        .ok_or(ClaimError::UnregisteredClaimPublisher { origin })?;
    let command = join_id(req.command_publisher);
    let command_node = services::publisher_node(&ports.command_service, command)
        .ok_or(ClaimError::UnregisteredCommandPublisher { command })?;
    if command_node != node {
        return Err(ClaimError::CommandPublisherOfAnotherNode {
            command,
            command_node,
            node,
        });
    }
    Ok(Claimant {
        node,
        pid,
        controller: req.controller,
        claim_publisher: origin,
        command_publisher: command,
    })
}

/// Why [`verify_claim`] refused a claim (iceoryx2 publisher and node ids, hex).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
enum ClaimError {
    #[error("claim publisher {origin:x} is not registered on the owner service")]
    UnregisteredClaimPublisher { origin: u128 },
    #[error("command publisher {command:x} is not registered on the command service")]
    UnregisteredCommandPublisher { command: u128 },
    #[error(
        "command publisher {command:x} belongs to node {command_node:x}, not to the claimant's node {node:x}"
    )]
    CommandPublisherOfAnotherNode {
        command: u128,
        command_node: u128,
        node: u128,
    },
}

/// JSON fields naming a claimant.
fn claimant_json(c: &Claimant) -> String {
    format!(
        ",\"pid\":{},\"controller\":\"{}\",\"node\":\"{:x}\",\"publisher\":\"{:x}\"",
        c.pid,
        controller_name(c.controller),
        c.node,
        c.command_publisher
    )
}

/// A claim waiting for a liveness check of the current owner.
#[derive(Clone, Copy)]
struct PendingClaim {
    claimant: Claimant,
    /// Owner generation being checked.
    generation: u64,
    /// `OwnerWatch::started` when the claim arrived.
    scans_started: u64,
}

/// Largest number of requests / command samples taken per cycle (each publisher's queue holds
/// one, at most [`services::MAX_PUBLISHERS`] publishers: a bound, not a limit in practice).
const MAX_SAMPLES_PER_CYCLE: usize = 2 * services::MAX_PUBLISHERS;

/// Takes the arm side's module health at bus cycle `cycle` and publishes it (no allocation:
/// `h` is the caller's buffer).
fn publish_health(
    ports: &BusPorts,
    arm_side: &dyn ArmSide,
    h: &mut ArmHealth,
    cycle: u64,
) -> anyhow::Result<()> {
    arm_side.health(h);
    h.cycle = cycle;
    h.stamp_mono_ns = clock::now_ns();
    ports
        .health
        .send_copy(*h)
        .map(|_| ())
        .map_err(|e| anyhow!("health: {e:?}"))
}

/// Runs the bus cycle of `arm_side` until a limit, a signal (`stop`) or an arm fault
/// ([`BusService::open`] + [`run_service`]).
pub fn run_bus(
    opts: &BusOptions,
    arm_side: &mut dyn ArmSide,
    stop: &AtomicBool,
) -> anyhow::Result<BusReport> {
    let service = BusService::open(&opts.arm)?;
    run_service(&service, opts, arm_side, stop)
}

/// Runs the bus cycle on an opened service (its arm name must be `opts.arm`); the service
/// outlives the run (a re-commissioned arm runs on the same service).
pub fn run_service(
    service: &BusService,
    opts: &BusOptions,
    arm_side: &mut dyn ArmSide,
    stop: &AtomicBool,
) -> anyhow::Result<BusReport> {
    if service.arm != opts.arm {
        anyhow::bail!(
            "bus service of arm {:?} used for arm {:?}",
            service.arm,
            opts.arm
        );
    }
    if opts.rate_hz == 0 {
        anyhow::bail!("--rate must be > 0 Hz");
    }
    let n = arm_side.dof();
    if n > MAX_JOINTS {
        anyhow::bail!(
            "{} joints, the real-time services carry at most {MAX_JOINTS}",
            n
        );
    }
    let period_ns = 1_000_000_000u64 / u64::from(opts.rate_hz);
    let ports = &service.ports;
    // The model's records, once (history 1 hands them to controllers that connect later; the
    // status period below runs `update_connections` so they get it without a new sample).
    let model_hash = super::model_hash(&opts.records)?;
    let model = ArmModel::new(&opts.records, model_hash)?;
    ports
        .model
        .send_copy(*model)
        .map_err(|e| anyhow!("model: {e:?}"))?;

    // Dead-controller and owner watch, off the real-time thread.
    let dead_count = Arc::new(AtomicU64::new(0));
    let dead_list: Arc<Mutex<Vec<DeadNode>>> = Arc::new(Mutex::new(Vec::new()));
    let watch_stop = Arc::new(AtomicBool::new(false));
    let owner_watch = Arc::new(OwnerWatch::default());
    let watcher = {
        let (count, list, wstop) = (dead_count.clone(), dead_list.clone(), watch_stop.clone());
        let ow = owner_watch.clone();
        let controller_node = services::control_node_name(&opts.arm);
        let every = std::time::Duration::from_millis(opts.watchdog_ms.max(1));
        std::thread::Builder::new()
            .name("dead-node-watch".into())
            .spawn(move || {
                // Not real-time: the node listing must not compete with the cycle.
                super::realtime::demote_current_thread();
                while !wstop.load(Ordering::Relaxed) {
                    ow.started.fetch_add(1, Ordering::SeqCst);
                    let watched = ow.watched.lock().ok().and_then(|w| *w);
                    if let Ok((found, owner)) =
                        services::scan_nodes(&controller_node, watched.map(|w| w.1))
                    {
                        if !found.is_empty() {
                            if let Ok(mut l) = list.lock() {
                                l.extend(found.iter().cloned());
                            }
                            count.fetch_add(found.len() as u64, Ordering::Relaxed);
                        }
                        if let (Some((generation, _)), Some(l)) = (watched, owner)
                            && l != Liveness::Alive
                        {
                            ow.gone_dead.store(l == Liveness::Dead, Ordering::SeqCst);
                            ow.gone_generation.store(generation, Ordering::SeqCst);
                        }
                    }
                    ow.done.fetch_add(1, Ordering::SeqCst);
                    // Sleep in slices so a stop or a check request is noticed within 2 ms.
                    let until = std::time::Instant::now() + every;
                    while !wstop.load(Ordering::Relaxed)
                        && !ow.check_now.swap(false, Ordering::SeqCst)
                        && std::time::Instant::now() < until
                    {
                        std::thread::sleep(every.min(std::time::Duration::from_millis(2)));
                    }
                }
            })
            .map_err(|e| anyhow!("spawning the dead-node watch thread: {e}"))?
    };

    let mut limits = LimitMonitor::from_records(&opts.records)?;
    if limits.dof() != n {
        anyhow::bail!(
            "the records name {} joints, the arm side has {n}",
            limits.dof()
        );
    }
    limits.set_enabled(opts.limit_check);
    if !opts.limit_check {
        crate::errln!(
            "bus: joint-limit check OFF (--no-limit-check): only the module firmware enforces limits"
        );
    }
    let mut status = ArmStatus::new(&opts.assembly, n as u32, model_hash, period_ns);
    let mut gate = CommandGate::new(opts.max_missed);
    let mut ownership = Ownership::new();
    let publish_status =
        |status: &mut ArmStatus, gate: &CommandGate, ownership: &Ownership, cycles: u64| {
            status.seq += 1;
            status.cycles = cycles;
            status.state = gate.state() as u32;
            status.missed_total = gate.missed_total();
            status.safe_stops = gate.safe_stops();
            status.foreign_commands = ownership.foreign_commands();
            status.refused_requests = ownership.refused();
            match ownership.owner() {
                Some(o) => {
                    status.owner_pid = o.who.pid;
                    status.owner_controller = o.who.controller;
                    status.owner_since_cycle = o.since_cycle;
                    status.owner_publisher = split_id(o.who.command_publisher);
                }
                None => {
                    status.owner_pid = 0;
                    status.owner_controller = 0;
                    status.owner_since_cycle = 0;
                    status.owner_publisher = [0; 2];
                }
            }
            ports.status.send_copy(*status).map(|_| ())
        };
    let mut health = ArmHealth::ZERO;
    publish_health(ports, arm_side, &mut health, 0)?;
    status.state = ArmState::Ready as u32;
    publish_status(&mut status, &gate, &ownership, 0).map_err(|e| anyhow!("status: {e:?}"))?;
    crate::errln!(
        "bus: arm {:?} on {}, {} joints, {} Hz, max {} missed",
        opts.arm,
        arm_side.describe(),
        n,
        opts.rate_hz,
        opts.max_missed
    );

    let buckets = 100_000;
    let mut stats = Stats {
        arm: Histogram::new(100, buckets),    // 0.1 µs buckets up to 10 ms
        rtt: Histogram::new(100, buckets),    // 0.1 µs buckets up to 10 ms
        jitter: Histogram::new(100, buckets), // 0.1 µs buckets up to 10 ms
        control: Histogram::new(10, buckets), // 10 ns buckets up to 1 ms
    };
    let mut st = JointState::ZERO;
    let mut tau = [0.0; MAX_JOINTS];
    let mut prev: Option<(u64, u64, u64)> = None; // (seq, reply_by, stamp) of the last state
    let mut k: u64 = 0;
    let mut running_cycles = 0u64;
    let mut deadline_misses = 0u64;
    let mut overruns = 0u64;
    let mut invalid = 0u64;
    let mut dead_seen = 0u64;
    let mut last_fresh: Option<u64> = None;
    let mut prev_start = 0u64;
    let t0 = clock::now_ns() + period_ns;
    let mut slot: u64 = 0; // grid slot of cycle k
    let status_every = u64::from(opts.rate_hz / 10).max(1);
    let mut auto_enable = opts.auto_enable;
    let mut pending: Option<PendingClaim> = None;
    // Event-path notes of this cycle, printed after the state is out (fixed size: no
    // allocation in the steady cycle).
    let mut new_foreign = [0u128; MAX_SAMPLES_PER_CYCLE];
    let mut granted: Option<Claimant> = None;
    let mut released: Option<(super::owner::Owner, bool)> = None;
    let mut refused: Option<(Claimant, Option<super::owner::Owner>)> = None;
    let mut unverified: Option<(u128, ClaimError)> = None;
    let mut refused_enable: Option<u128> = None;
    let mut last_refused_origin: u128 = 0;
    let result: anyhow::Result<()> = loop {
        let start_nominal = t0 + slot * period_ns;
        clock::wait_until(start_nominal, opts.pacing);
        let start = clock::now_ns();
        if stop.load(Ordering::Relaxed) || SIGNALLED.load(Ordering::Relaxed) {
            break Ok(());
        }
        if k > 0 {
            stats
                .jitter
                .record((start - prev_start).abs_diff(period_ns));
        }
        prev_start = start;

        // The owner's node exited or died: ownership passes, the arm stops.
        let gone = owner_watch.gone_generation.load(Ordering::SeqCst);
        if gone != 0
            && let Some(o) = ownership.release_if(gone)
        {
            gate.force_safe_stop();
            released = Some((o, owner_watch.gone_dead.load(Ordering::SeqCst)));
            if let Ok(mut w) = owner_watch.watched.lock() {
                *w = None;
            }
        }
        // Claim and enable requests.
        let mut enable = false;
        let mut request_error = None;
        for _ in 0..MAX_SAMPLES_PER_CYCLE {
            let (origin, req) = match ports.owner.receive() {
                Ok(Some(s)) => (s.origin().value(), *s.payload()),
                Ok(None) => break,
                Err(e) => {
                    request_error = Some(anyhow!("owner subscriber: {e:?}"));
                    break;
                }
            };
            match req.kind {
                REQUEST_CLAIM => match verify_claim(ports, origin, &req) {
                    Ok(c) => match ownership.claim(&c, k, None) {
                        Claim::Granted => granted = Some(c),
                        Claim::AlreadyOwner | Claim::Refused(_) => {}
                        Claim::CheckOwner(o) => {
                            if pending.is_none() {
                                pending = Some(PendingClaim {
                                    claimant: c,
                                    generation: o.generation,
                                    scans_started: owner_watch.started.load(Ordering::SeqCst),
                                });
                                owner_watch.check_now.store(true, Ordering::SeqCst);
                            }
                            // else: one check at a time; the claimant repeats its claim.
                        }
                    },
                    Err(why) => {
                        if origin != last_refused_origin {
                            unverified = Some((origin, why));
                        }
                        status.refused_publisher = req.command_publisher;
                        last_refused_origin = origin;
                    }
                },
                REQUEST_ENABLE => {
                    if ownership.may_enable(origin) {
                        enable = true;
                    } else if origin != last_refused_origin {
                        refused_enable = Some(origin);
                        last_refused_origin = origin;
                    }
                }
                _ => {
                    ownership.may_enable(0); // counted as refused
                }
            }
        }
        if let Some(e) = request_error {
            break Err(e);
        }
        // A claim waiting for the owner's liveness: decided once a scan that started after
        // it has completed.
        if let Some(p) = pending
            && owner_watch.done.load(Ordering::SeqCst) > p.scans_started
        {
            pending = None;
            let current = ownership.owner().map(|o| o.generation);
            let gone = owner_watch.gone_generation.load(Ordering::SeqCst) == p.generation;
            let alive = if current == Some(p.generation) {
                Some(!gone)
            } else {
                None // the owner changed meanwhile: judge against the new one
            };
            let before = ownership.owner().copied();
            match ownership.claim(&p.claimant, k, alive) {
                Claim::Granted => {
                    if let Some(o) = before {
                        gate.force_safe_stop();
                        released = Some((o, owner_watch.gone_dead.load(Ordering::SeqCst)));
                    }
                    granted = Some(p.claimant);
                }
                Claim::Refused(o) => {
                    status.refused_publisher = split_id(p.claimant.command_publisher);
                    if p.claimant.claim_publisher != last_refused_origin {
                        refused = Some((p.claimant, Some(o)));
                    }
                    last_refused_origin = p.claimant.claim_publisher;
                }
                Claim::AlreadyOwner | Claim::CheckOwner(_) => {}
            }
        }
        if let Some(c) = &granted
            && let Some(o) = ownership.owner()
            && let Ok(mut w) = owner_watch.watched.lock()
        {
            *w = Some((o.generation, c.node));
        }
        if auto_enable {
            enable = true;
            auto_enable = false;
        }
        // The newest command of the owner's publisher; any other publisher's are dropped.
        let mut command: Option<TorqueCommand> = None;
        let mut n_foreign = 0usize;
        let mut command_error = None;
        for _ in 0..MAX_SAMPLES_PER_CYCLE {
            match ports.command.receive() {
                Ok(Some(s)) => {
                    let origin = s.origin().value();
                    match ownership.command_from(origin) {
                        Source::Owner => command = Some(*s.payload()),
                        Source::FormerOwner => {}
                        Source::Foreign { first } => {
                            if first && n_foreign < new_foreign.len() {
                                new_foreign[n_foreign] = origin;
                                n_foreign += 1;
                            }
                        }
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    command_error = Some(anyhow!("command subscriber: {e:?}"));
                    break;
                }
            }
        }
        if let Some(e) = command_error {
            break Err(e);
        }
        let command = command.filter(|c| {
            let ok = c.n as usize == n && c.tau[..n].iter().all(|t| t.is_finite());
            if !ok {
                invalid += 1;
            }
            ok
        });
        let (expected, reply_by, stamp) = match prev {
            Some((s, r, t)) => (Some(s), r, t),
            None => (None, 0, 0),
        };
        // A dead controller node stops the arm at once (no need to wait for max_missed).
        let dead_now = dead_count.load(Ordering::Relaxed);
        let controller_died = dead_now > dead_seen;
        let was_running = gate.state() == ArmState::Running;
        let mut out = gate.cycle(expected, reply_by, command.as_ref(), enable);
        if out.event == Some(ArmEvent::Enabled) {
            // Joints enabled beyond a position limit may come back, not go further out.
            limits.on_enable(&st.q[..n]);
        }
        if was_running {
            running_cycles += 1;
            if out.miss.is_some() {
                deadline_misses += 1;
            }
        }
        if let Some(c) = &command
            && expected == Some(c.answers_seq)
            && c.mode == super::payload::MODE_TORQUE
        {
            // Every answer to the last state, late ones included.
            stats.rtt.record(c.sent_mono_ns.saturating_sub(stamp));
            stats.control.record(c.compute_ns);
        }
        if out.actuation == Actuation::Apply
            && let Some(c) = &command
        {
            tau = c.tau;
            last_fresh = Some(k);
        }
        if controller_died && gate.state() == ArmState::Running {
            gate.force_safe_stop();
            out.actuation = Actuation::Brake;
        }
        let arm0 = clock::now_ns();
        let exchanged = arm_side.exchange(out.actuation, &tau, &mut st);
        stats.arm.record(clock::now_ns() - arm0);
        if let Err(e) = exchanged {
            // What the master heard (a lost heartbeat, an EMCY) before the fault's status.
            let _ = publish_health(ports, arm_side, &mut health, k);
            gate.set_state(ArmState::Fault);
            status.last_event = ArmEvent::ArmFault as u32;
            status.event_cycle = k;
            let _ = publish_status(&mut status, &gate, &ownership, k);
            let msg = serde_json::to_string(&format!("{e:#}")).unwrap_or_default();
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ArmEvent::ArmFault,
                &format!(",\"error\":{msg}"),
            );
            break Err(e.context(format!("arm side failed at cycle {k}")));
        }
        let mut limit_hit: Option<LimitViolation> = None;
        if gate.state() == ArmState::Running
            && let Some(v) = limits.check(&st.q[..n], &st.dq[..n])
        {
            gate.force_safe_stop();
            limit_hit = Some(v);
        }
        st.seq = k;
        st.t_ns = k * period_ns;
        st.period_ns = period_ns;
        st.arm_state = gate.state() as u32;
        st.reply_by_mono_ns = t0 + (slot + 1) * period_ns;
        st.stamp_mono_ns = clock::now_ns();
        if let Err(e) = ports.state.send_copy(st) {
            break Err(anyhow!("publishing state: {e:?}"));
        }
        if let Err(e) = ports.wake.notify() {
            break Err(anyhow!("wake notifier: {e:?}"));
        }
        prev = Some((k, st.reply_by_mono_ns, st.stamp_mono_ns));

        // Event path.
        let mut changed = false;
        if let Some(ev) = out.event {
            status.last_event = ev as u32;
            status.event_cycle = k;
            changed = true;
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ev,
                &format!(
                    ",\"missed_total\":{},\"consecutive_missed\":{},\"last_fresh_cycle\":{}",
                    gate.missed_total(),
                    gate.consecutive_missed(),
                    last_fresh.map_or("null".to_string(), |c| c.to_string())
                ),
            );
        }
        if let Some(v) = limit_hit {
            status.last_event = ArmEvent::SafeStopLimit as u32;
            status.event_cycle = k;
            status.limit_joint = v.joint as u32;
            status.limit_kind = u32::from(v.limit.code());
            status.limit_value = v.limit_value;
            status.limit_measured = v.measured;
            changed = true;
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ArmEvent::SafeStopLimit,
                &format!(
                    ",\"joint\":{},\"limit\":\"{}\",\"limit_value\":{},\"measured\":{},\"message\":\"{v}\"",
                    v.joint,
                    v.limit.name(),
                    // The record stores f32: print its shortest form (0.01, not 0.00999…).
                    json_num(v.limit_value as f32),
                    json_num(v.measured)
                ),
            );
        }
        if controller_died {
            dead_seen = dead_now;
            let nodes: Vec<String> = dead_list
                .lock()
                .map(|mut l| {
                    l.drain(..)
                        .map(|d| format!("\"{}:{}\"", d.name, d.pid))
                        .collect()
                })
                .unwrap_or_default();
            status.last_event = ArmEvent::ControllerDead as u32;
            status.event_cycle = k;
            changed = true;
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ArmEvent::ControllerDead,
                &format!(
                    ",\"nodes\":[{}],\"state\":\"{}\"",
                    nodes.join(","),
                    gate.state().name()
                ),
            );
        }
        if let Some((o, dead)) = released.take() {
            status.last_event = ArmEvent::OwnerReleased as u32;
            status.event_cycle = k;
            changed = true;
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ArmEvent::OwnerReleased,
                &format!(
                    "{},\"since_cycle\":{},\"node_state\":\"{}\",\"state\":\"{}\"",
                    claimant_json(&o.who),
                    o.since_cycle,
                    if dead { "dead" } else { "exited" },
                    gate.state().name()
                ),
            );
        }
        if let Some(c) = granted.take() {
            status.last_event = ArmEvent::OwnerGranted as u32;
            status.event_cycle = k;
            changed = true;
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ArmEvent::OwnerGranted,
                &claimant_json(&c),
            );
        }
        if let Some((c, owner)) = refused.take() {
            status.last_event = ArmEvent::RequestRefused as u32;
            status.event_cycle = k;
            changed = true;
            let owner = owner.map_or(String::new(), |o| {
                format!(
                    ",\"owner_pid\":{},\"owner_controller\":\"{}\",\"owner_since_cycle\":{}",
                    o.who.pid,
                    controller_name(o.who.controller),
                    o.since_cycle
                )
            });
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ArmEvent::RequestRefused,
                &format!(",\"request\":\"claim\"{}{owner}", claimant_json(&c)),
            );
        }
        for (what, origin, why) in [
            (
                "claim",
                unverified.map(|(o, _)| o),
                unverified.take().map(|(_, why)| why),
            ),
            ("enable", refused_enable.take(), None),
        ] {
            let Some(origin) = origin else { continue };
            status.last_event = ArmEvent::RequestRefused as u32;
            status.event_cycle = k;
            changed = true;
            let pid = services::publisher_node_pid(&ports.owner_service, origin)
                .map_or("null".to_string(), |(_, p)| p.to_string());
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ArmEvent::RequestRefused,
                &format!(
                    ",\"request\":\"{what}\",\"request_publisher\":\"{origin:x}\",\"pid\":{pid},\
                     \"message\":\"{what} request from publisher {origin:x} (pid {pid}) refused: {}\"",
                    match why {
                        Some(why) => format!("not verifiable: {why}"),
                        None => "not the owner".to_string(),
                    }
                ),
            );
        }
        for &origin in &new_foreign[..n_foreign] {
            status.last_event = ArmEvent::ForeignCommand as u32;
            status.event_cycle = k;
            changed = true;
            let (node, pid) = services::publisher_node_pid(&ports.command_service, origin)
                .map_or(("null".to_string(), "null".to_string()), |(n, p)| {
                    (format!("\"{n:x}\""), p.to_string())
                });
            print_event(
                opts.events_to_stderr,
                &opts.arm,
                k,
                ArmEvent::ForeignCommand,
                &format!(
                    ",\"publisher\":\"{origin:x}\",\"node\":{node},\"pid\":{pid},\
                     \"foreign_commands\":{},\"message\":\"foreign command publisher {origin:x} \
                     (pid {pid}) refused: not the owner's\"",
                    ownership.foreign_commands()
                ),
            );
        }
        if changed || k.is_multiple_of(status_every) {
            if let Err(e) = publish_health(ports, arm_side, &mut health, k) {
                break Err(e);
            }
            if let Err(e) = publish_status(&mut status, &gate, &ownership, k + 1) {
                break Err(anyhow!("status: {e:?}"));
            }
            if let Err(e) = ports.model.update_connections() {
                break Err(anyhow!("model: {e:?}"));
            }
        }

        k += 1;
        if opts.max_cycles.is_some_and(|m| k >= m)
            || opts.max_running_cycles.is_some_and(|m| running_cycles >= m)
        {
            break Ok(());
        }
        slot += 1;
        let now = clock::now_ns();
        let next = t0 + slot * period_ns;
        if now > next + period_ns {
            let skip = (now - next) / period_ns;
            overruns += skip;
            slot += skip;
        }
    };
    watch_stop.store(true, Ordering::Relaxed);
    // Leave the arm braked and say so.
    let _ = arm_side.exchange(Actuation::Brake, &tau, &mut st);
    if gate.state() != ArmState::Fault {
        gate.set_state(ArmState::Ready);
    }
    let _ = publish_health(ports, arm_side, &mut health, k);
    status.last_event = ArmEvent::Shutdown as u32;
    status.event_cycle = k;
    let _ = publish_status(&mut status, &gate, &ownership, k);
    print_event(opts.events_to_stderr, &opts.arm, k, ArmEvent::Shutdown, "");
    let _ = watcher.join();
    result?;
    let us = |v: u64| v as f64 / 1000.0;
    Ok(BusReport {
        rate_hz: opts.rate_hz,
        cycles: k,
        running_cycles,
        deadline_misses,
        overruns,
        invalid_commands: invalid,
        foreign_commands: ownership.foreign_commands(),
        refused_requests: ownership.refused(),
        safe_stops: gate.safe_stops(),
        round_trip_us: [
            us(stats.rtt.quantile(0.5)),
            us(stats.rtt.quantile(0.99)),
            us(stats.rtt.quantile(0.999)),
            us(stats.rtt.max()),
        ],
        period_jitter_us: [
            us(stats.jitter.quantile(0.5)),
            us(stats.jitter.quantile(0.99)),
            us(stats.jitter.max()),
        ],
        control_ns: [stats.control.quantile(0.5), stats.control.quantile(0.99)],
        arm_us: [
            us(stats.arm.quantile(0.5)),
            us(stats.arm.quantile(0.99)),
            us(stats.arm.max()),
        ],
        final_state: gate.state().name(),
    })
}
