//! The bus-cycle process loop (`modrob bus`): paces the arm side against absolute deadlines,
//! gates the controller's commands ([`CommandGate`]), publishes state and status, watches for a
//! dead controller node.
//!
//! Cycle k (nominal start `t₀ + k·T`, `CLOCK_MONOTONIC`):
//! 1. sleep (or spin) until the start; drain enable requests; take the newest command;
//! 2. the gate decides apply / hold / brake for the command answering state k−1;
//! 3. the arm side actuates and advances one period, the state k is sampled;
//! 4. publish state k (reply by `t₀ + (k+1)·T`), notify the wake event;
//! 5. events (enable, safe stop, dead controller) update the status service and print one
//!    JSON line on stdout (event path only; the steady cycle allocates nothing).
//!
//! A start more than one period late skips the missed grid slots (counted as overruns) rather
//! than bursting to catch up.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::anyhow;
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::update_connections::UpdateConnections;
use serde::Serialize;

use super::arm::ArmSide;
use super::clock::{self, Pacing};
use super::gate::{Actuation, CommandGate};
use super::histogram::Histogram;
use super::payload::{
    ArmEvent, ArmModel, ArmState, ArmStatus, JointState, MAX_JOINTS, TorqueCommand,
};
use super::services::{self, BusPorts, DeadNode};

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
    /// Safe stops.
    pub safe_stops: u64,
    /// State publish → command sent, µs, over every command answering the last state (late
    /// ones included): p50, p99, p99.9, max.
    pub round_trip_us: [f64; 4],
    /// |actual period − T|, µs: p50, p99, max.
    pub period_jitter_us: [f64; 3],
    /// Controller's compute time per command, ns: p50, p99.
    pub control_ns: [u64; 2],
    /// Time the arm side took per cycle (actuate, advance or SYNC + TPDO collection), µs:
    /// p50, p99, max.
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

fn print_event(to_stderr: bool, arm: &str, cycle: u64, event: ArmEvent, extra: &str) {
    let reason = event
        .reason()
        .map(|r| format!(",\"reason\":\"{r}\""))
        .unwrap_or_default();
    let line = format!(
        "{{\"arm\":\"{arm}\",\"event\":\"{}\",\"cycle\":{cycle}{reason}{extra}}}",
        event.name()
    );
    if to_stderr {
        eprintln!("{line}");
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
            eprintln!("bus: removed the resources of {cleaned} dead iceoryx2 node(s)");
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

    // Dead-controller watch, off the real-time thread.
    let dead_count = Arc::new(AtomicU64::new(0));
    let dead_list: Arc<Mutex<Vec<DeadNode>>> = Arc::new(Mutex::new(Vec::new()));
    let watch_stop = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (count, list, wstop) = (dead_count.clone(), dead_list.clone(), watch_stop.clone());
        let controller_node = services::control_node_name(&opts.arm);
        let every = std::time::Duration::from_millis(opts.watchdog_ms.max(1));
        std::thread::Builder::new()
            .name("dead-node-watch".into())
            .spawn(move || {
                // Not real-time: the node listing must not compete with the cycle.
                super::realtime::demote_current_thread();
                while !wstop.load(Ordering::Relaxed) {
                    if let Ok(found) = services::find_dead_nodes(&controller_node)
                        && !found.is_empty()
                    {
                        if let Ok(mut l) = list.lock() {
                            l.extend(found.iter().cloned());
                        }
                        count.fetch_add(found.len() as u64, Ordering::Relaxed);
                    }
                    // Sleep in slices so a stop is noticed within 10 ms.
                    let until = std::time::Instant::now() + every;
                    while !wstop.load(Ordering::Relaxed) && std::time::Instant::now() < until {
                        std::thread::sleep(every.min(std::time::Duration::from_millis(10)));
                    }
                }
            })
            .map_err(|e| anyhow!("spawning the dead-node watch thread: {e}"))?
    };

    let mut status = ArmStatus::new(&opts.assembly, n as u32, model_hash, period_ns);
    let mut gate = CommandGate::new(opts.max_missed);
    let publish_status = |status: &mut ArmStatus, gate: &CommandGate, cycles: u64| {
        status.seq += 1;
        status.cycles = cycles;
        status.state = gate.state() as u32;
        status.missed_total = gate.missed_total();
        status.safe_stops = gate.safe_stops();
        ports.status.send_copy(*status).map(|_| ())
    };
    status.state = ArmState::Ready as u32;
    publish_status(&mut status, &gate, 0).map_err(|e| anyhow!("status: {e:?}"))?;
    eprintln!(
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

        let mut enable = false;
        match ports.enable.try_wait(|_| enable = true) {
            // A signal interrupted the read: the stop flag is checked next cycle.
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => break Err(anyhow!("enable listener: {e:?}")),
        }
        if auto_enable {
            enable = true;
            auto_enable = false;
        }
        let command: Option<TorqueCommand> = match ports.command.receive() {
            Ok(Some(s)) => Some(*s.payload()),
            Ok(None) => None,
            Err(e) => break Err(anyhow!("command subscriber: {e:?}")),
        };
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
            gate.set_state(ArmState::Fault);
            status.last_event = ArmEvent::ArmFault as u32;
            status.event_cycle = k;
            let _ = publish_status(&mut status, &gate, k);
            print_event(opts.events_to_stderr, &opts.arm, k, ArmEvent::ArmFault, "");
            break Err(e.context(format!("arm side failed at cycle {k}")));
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
        if changed || k.is_multiple_of(status_every) {
            if let Err(e) = publish_status(&mut status, &gate, k + 1) {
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
    status.last_event = ArmEvent::Shutdown as u32;
    status.event_cycle = k;
    let _ = publish_status(&mut status, &gate, k);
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
