//! The cyclic states of the CANopen master as one sans-IO machine ([`Cyclic`], same shape as
//! [`super::Master`]): frames and time in ([`Cyclic::handle_frame`], [`Cyclic::handle_timeout`]),
//! frames to send ([`Cyclic::poll_transmit`]), the next deadline ([`Cyclic::poll_timeout`]) and
//! typed events ([`Cyclic::poll_event`]) out; commands ([`Cyclic::configure`],
//! [`Cyclic::cycle`], [`Cyclic::quick_stop`], [`Cyclic::enable`], [`Cyclic::stop`]) in. It
//! never reads a clock. Nothing is allocated after construction: per joint an
//! [`SdoClient`] in a `heapless::Vec` of capacity `N`, frames and events in fixed queues.
//!
//! Built from what commissioning produced ([`JointSpec`]: node-ID, serial, joint type, rated
//! torque and torque limit of every joint in chain order). It runs
//!
//! * **configuration** ([`Cyclic::configure`]), joint by joint on each joint's own SDO client
//!   ([`program`]): the refusal check first (0x2004 module status, 0x1018:4 serial — no object
//!   is written before every joint passed), NMT *enter pre-operational*, the PDO configuration
//!   (0x2006 counts/rev; RPDO1 0x1400/0x1600 for the joint's torque group slot, TPDO1
//!   0x1800/0x1A00 position [+ velocity]; 0x6060 = 10 CST; 0x1016:1 consumer of the host
//!   heartbeat), NMT *start*, then the CiA 402 enable (controlword 0x06 → 0x07 → 0x0F via SDO,
//!   statusword 0x6041 must read *Operation enabled*); a failed enable disables every joint
//!   again (controlword 0, NMT pre-operational) before [`Event::Done`] reports the error;
//! * the **host heartbeat producer** ([`HeartbeatProducer`], `0x700 + host`, from
//!   [`Cyclic::configure`] until the machine stops) and **heartbeat consumers** of every watched
//!   module ([`Cyclic::watch`]: lost, boot-up, a joint not operational → typed events naming
//!   node and serial);
//! * the **SYNC producer** ([`SyncProducer`]): while an SDO program runs after NMT start, zero
//!   torques + SYNC every period ("feed": an enabled drive faults without commands); in the
//!   running state one SYNC per [`Cyclic::cycle`];
//! * the **PDO exchange** ([`Cyclic::cycle`]): the torques (N·m → ‰ of the rated torque,
//!   [`crate::profile::permille_from_nm`], clamped to the record's limit) go out at once in the
//!   group RPDOs ([`crate::pdo::TorqueGroup`], 4 joints per frame), then — when due — the host
//!   heartbeat, then SYNC once the torque frames can have had the bus (SYNC, COB-ID 0x080, would
//!   win the arbitration against them); the TPDOs answering it are collected into
//!   [`Cyclic::reading`] until all arrived or the window ends ([`Event::Sampled`]); a joint
//!   missing more than [`Config::max_consecutive_misses`] cycles in a row is
//!   [`Event::TpdoLost`]; TPDOs outside a window are counted late;
//! * **EMCY** decoded into [`Event::Emcy`];
//! * **quick stop / stop** ([`Cyclic::quick_stop`], [`Cyclic::stop`]) within
//!   [`Config::stop_bound`] whatever the modules do: past the bound the transfers are abandoned;
//!   `stop` sends NMT *enter pre-operational* to every joint in any case.
//!
//! While an SDO program runs, every timer still fires: heartbeats and the zero-torque feed need
//! no interleaving by hand. Time is the pump's (virtual time of the simulator, the monotonic
//! clock of a real bus); the machine has no rule about either.

#[doc(hidden)]
pub mod fuzz;
pub mod program;
#[cfg(test)]
mod tests;

use crate::cob::NodeId;
use crate::emcy::Emcy;
use crate::heartbeat::{HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
use crate::lss::UnconfiguredProbe;
use crate::nmt::{NmtCommand, NmtRequest, NmtState};
use crate::pdo::TorqueGroup;
use crate::profile;
use crate::record::JointType;
use crate::sdo::AbortCode;
use crate::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use crate::sync::SyncProducer;
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;
use crate::wire::bit_time::frame_bits;

use program::{Op, Program, Read, SetupOf, refusal_reason};

/// Capacity of the transmit queue (NMT, RPDOs, heartbeat, SYNC; SDO frames come from the
/// clients): NMT to 127 nodes plus a cycle's 32 torque frames, heartbeat and SYNC.
pub const TX_QUEUE: usize = 192;
/// Capacity of the event queue.
pub const EVENT_QUEUE: usize = 64;

/// TPDO content.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TpdoLayout {
    /// 0x6064 position (i32) + 0x606C velocity (i32): 8 bytes.
    PositionVelocity,
    /// 0x6064 position only: 4 bytes (velocity then comes from the host's Kalman filter).
    PositionOnly,
}

impl TpdoLayout {
    /// Payload bytes.
    pub const fn bytes(self) -> usize {
        match self {
            TpdoLayout::PositionVelocity => 8,
            TpdoLayout::PositionOnly => 4,
        }
    }
}

/// One joint module as commissioning found it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointSpec {
    /// Node-ID (= chain position).
    pub node: NodeId,
    /// Serial number (0x1018:4, checked again before anything is written).
    pub serial: u32,
    /// Revolute (q in rad) or prismatic (q in m).
    pub joint_type: JointType,
    /// Rated torque, N·m (N): the unit of the ‰ commands is 1/1000 of it.
    pub rated_torque: f64,
    /// Torque limit of the record, N·m (N): commands are clamped to it.
    pub torque_limit: f64,
}

/// Settings of the cyclic master.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Config {
    /// Control (SYNC) period.
    pub period: Duration,
    /// Bus bit rate, bit/s: SYNC waits for the torque frames' worst-case bus time.
    pub bitrate: u32,
    /// TPDO content.
    pub layout: TpdoLayout,
    /// The host's node-ID (heartbeat on 0x700 + host).
    pub host: NodeId,
    /// Host heartbeat period.
    pub host_heartbeat: Duration,
    /// Consumer time written to every joint's 0x1016:1, ms.
    pub consumer_ms: u16,
    /// A joint may miss this many TPDOs in a row; one more is [`Event::TpdoLost`].
    pub max_consecutive_misses: u32,
    /// SDO client settings.
    pub sdo: ClientConfig,
    /// Total bound of [`Cyclic::configure`].
    pub configure_bound: Duration,
    /// Total bound of [`Cyclic::enable`].
    pub enable_bound: Duration,
    /// Total bound of [`Cyclic::quick_stop`], [`Cyclic::stop`] and of disabling the drives again
    /// after a failed enable.
    pub stop_bound: Duration,
}

/// What a command was.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// [`Cyclic::configure`].
    Configure,
    /// [`Cyclic::quick_stop`].
    QuickStop,
    /// [`Cyclic::enable`].
    Enable,
    /// [`Cyclic::stop`].
    Stop,
}

impl Action {
    /// What it does, for messages.
    pub const fn describe(self) -> &'static str {
        match self {
            Action::Configure => "drive configuration",
            Action::QuickStop => "quick stop",
            Action::Enable => "enabling the drives",
            Action::Stop => "bringing the arm to rest",
        }
    }
}

/// Why a command failed. Every variant that concerns a module names its node and serial.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Error {
    /// An SDO transfer failed for good.
    Sdo {
        /// Node.
        node: NodeId,
        /// Commissioned serial.
        serial: u32,
        /// `true`: a write (download), `false`: a read.
        write: bool,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Why.
        error: ClientError,
    },
    /// A read value has the wrong size.
    Length {
        /// Node.
        node: NodeId,
        /// Serial.
        serial: u32,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Expected bytes.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// 0x2004 says the module will not enable torque.
    RecordRefused {
        /// Node.
        node: NodeId,
        /// Serial.
        serial: u32,
        /// 0x2004 value.
        status: u32,
        /// Decoded reason.
        reason: &'static str,
    },
    /// 0x1018:4 is not the commissioned serial (the module was swapped).
    SerialMismatch {
        /// Node.
        node: NodeId,
        /// Commissioned serial.
        expected: u32,
        /// Serial the module reports.
        found: u32,
    },
    /// The statusword after the enable sequence is not *Operation enabled*.
    NotEnabled {
        /// Node.
        node: NodeId,
        /// Serial.
        serial: u32,
        /// Statusword read back.
        statusword: u16,
    },
    /// The command's total bound passed; `node` had not finished.
    Timeout {
        /// The command.
        action: Action,
        /// First joint that had not finished.
        node: NodeId,
        /// Its serial.
        serial: u32,
        /// The bound.
        limit: Duration,
    },
    /// [`Cyclic::abort`] was called.
    Aborted,
}

/// What the machine reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    /// A command ended (`error: None`: it succeeded).
    Done {
        /// The command.
        action: Action,
        /// The first failure.
        error: Option<Error>,
    },
    /// The cycle whose SYNC went out at `sync` is complete: [`Cyclic::reading`] has every
    /// joint's value (fresh or kept from before).
    Sampled {
        /// Bus time the SYNC was handed out.
        sync: Instant,
    },
    /// A joint's TPDO was missing more than [`Config::max_consecutive_misses`] cycles in a row.
    TpdoLost {
        /// Joint index (chain order, links skipped).
        joint: usize,
        /// Node.
        node: NodeId,
        /// Serial.
        serial: u32,
        /// Consecutive misses.
        misses: u32,
    },
    /// A watched module's heartbeat stopped.
    HeartbeatLost {
        /// Node.
        node: NodeId,
        /// Serial.
        serial: u32,
        /// The consumer time.
        timeout: Duration,
    },
    /// A watched module sent a boot-up: it was reset.
    NodeReset {
        /// Node.
        node: NodeId,
        /// Serial.
        serial: u32,
    },
    /// A watched joint's heartbeat reports a state other than operational.
    NodeState {
        /// Node.
        node: NodeId,
        /// Serial.
        serial: u32,
        /// The state.
        state: NmtState,
    },
    /// A module without node-ID answered the LSS probe ([`Cyclic::probe_unconfigured`]): one
    /// was plugged in (or reset without a stored node-ID) after commissioning. Reported once per
    /// probe start.
    UnconfiguredModule,
    /// An emergency message (any node).
    Emcy {
        /// Node.
        node: NodeId,
        /// Joint index if the node is a joint.
        joint: Option<usize>,
        /// The message.
        emcy: Emcy,
    },
}

/// Who places the SYNC of a [`Cyclic::cycle`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pace {
    /// The machine's own grid `t_k = t_0 + k T` (the first point a whole multiple of the period
    /// after configuration); the TPDOs are collected for one period. A command so late that
    /// the torque frames cannot be on the wire before `t_k` moves SYNC later and counts an
    /// overrun.
    Grid,
    /// SYNC as soon as the torque frames can have had the bus; TPDOs collected for `collect`.
    Now {
        /// Collection window after SYNC.
        collect: Duration,
    },
}

/// Misuse of [`Cyclic::cycle`]; nothing was sent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CommandError {
    /// Not in the running state, or a cycle is still open.
    NotReady,
    /// `tau.len()` is not the number of joints.
    TorqueLength {
        /// Joints.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A torque is NaN or infinite.
    NonFinite {
        /// Joint index.
        joint: usize,
        /// Node.
        node: NodeId,
        /// The value.
        value: f64,
    },
}

/// Misuse of [`Cyclic::new`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BuildError {
    /// No joint.
    NoJoints,
    /// More joints than the capacity `N`.
    TooManyJoints {
        /// Capacity.
        capacity: usize,
    },
    /// A node-ID appears twice.
    DuplicateNode(NodeId),
}

/// One joint's last TPDO.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Reading {
    /// 0x6064 position actual value, counts.
    pub counts: i32,
    /// 0x606C velocity actual value, counts/s (0 unless the layout maps it).
    pub velocity: i32,
    /// Received in the last cycle (`false`: the values are kept from before).
    pub fresh: bool,
}

/// Counters of the cyclic exchange.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Cycles completed.
    pub cycles: u64,
    /// TPDOs missing at the end of their window.
    pub missed_tpdos: u64,
    /// TPDOs that arrived outside a window.
    pub late_tpdos: u64,
    /// [`Pace::Grid`] cycles commanded after their SYNC time could be met.
    pub overruns: u64,
    /// Largest time from SYNC to a TPDO.
    pub max_collect: Duration,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Built, not configured.
    Idle,
    /// An SDO program runs on every joint.
    Program {
        program: Program,
        /// The command it belongs to.
        action: Action,
        /// End of the command's bound.
        deadline: Instant,
        limit: Duration,
    },
    /// Configured, drives enabled or quick-stopped: cycles on command.
    Ready,
    /// Configuration failed.
    Failed,
    /// [`Cyclic::stop`] finished.
    Stopped,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum CycleState {
    Idle,
    /// Torques out, SYNC at `at`, window `collect`.
    Pending {
        at: Instant,
        collect: Duration,
    },
    /// SYNC out at `sync`; collecting until `until`.
    Collecting {
        sync: Instant,
        until: Instant,
    },
}

#[derive(Clone, Debug)]
struct Slot {
    spec: JointSpec,
    max_permille: i16,
    counts_per_rev: u32,
    setup: SetupOf,
    client: SdoClient,
    step: u8,
    started: bool,
    done: bool,
    tx: [u8; 4],
    rx: [u8; 8],
    reading: Reading,
    received: bool,
    misses: u32,
}

/// The cyclic master of one arm, for up to `N` joints (and `N` watched modules).
#[derive(Clone, Debug)]
pub struct Cyclic<const N: usize> {
    cfg: Config,
    phase: Phase,
    slots: heapless::Vec<Slot, N>,
    /// Node-ID → joint index + 1 (0: not a joint).
    node_joint: [u8; 128],
    /// Torque groups: (COB-ID, first joint, joints).
    groups: heapless::Vec<(u16, u8, u8), 32>,
    out: heapless::Deque<CanFrame, TX_QUEUE>,
    events: heapless::Deque<Event, EVENT_QUEUE>,
    heartbeat: HeartbeatProducer,
    heartbeat_on: bool,
    sync: SyncProducer,
    /// Zero torques + SYNC every period while a program runs.
    feed: bool,
    consumer: HeartbeatConsumer<N>,
    /// Watched modules: (node, serial).
    watched: heapless::Vec<(NodeId, u32), N>,
    watch_timeout: Duration,
    /// LSS probe for modules plugged in after commissioning (sent after a cycle's TPDOs).
    probe: UnconfiguredProbe,
    cycle: CycleState,
    /// Next point of the SYNC grid.
    grid: Instant,
    /// The last SYNC was a cycle's (not a feed's): TPDOs outside a window are late.
    cycle_sync: bool,
    /// Time of the last SYNC handed out.
    last_sync: Instant,
    /// No cycle's SYNC before this: one period after the last feed SYNC, so that the TPDOs
    /// answering it are not taken for the cycle's.
    quiet_until: Instant,
    first_error: Option<Error>,
    counters: Counters,
    rr: usize,
}

impl<const N: usize> Cyclic<N> {
    /// A machine for `joints` (chain order) with `cfg`; idle until [`Self::configure`].
    pub fn new(joints: &[JointSpec], cfg: Config) -> Result<Self, BuildError> {
        if joints.is_empty() {
            return Err(BuildError::NoJoints);
        }
        if joints.len() > N || joints.len() > 127 {
            return Err(BuildError::TooManyJoints { capacity: N });
        }
        let mut slots = heapless::Vec::new();
        let mut node_joint = [0u8; 128];
        let mut groups = heapless::Vec::new();
        let consumer = u32::from(cfg.host.get()) << 16 | u32::from(cfg.consumer_ms);
        for (j, spec) in joints.iter().enumerate() {
            let k = usize::from(spec.node.get());
            if node_joint[k] != 0 {
                return Err(BuildError::DuplicateNode(spec.node));
            }
            node_joint[k] = j as u8 + 1;
            let slot = (j % TorqueGroup::JOINTS_PER_FRAME) as u8;
            if slot == 0 {
                let len = (joints.len() - j).min(TorqueGroup::JOINTS_PER_FRAME);
                let _ = groups.push((0x200 + u16::from(spec.node.get()), j as u8, len as u8));
            }
            let group_cob = groups.last().map_or(0, |g: &(u16, u8, u8)| g.0);
            let s = Slot {
                spec: *spec,
                max_permille: profile::max_command_permille(spec.torque_limit, spec.rated_torque),
                counts_per_rev: 1,
                setup: SetupOf {
                    rpdo_cob_id: group_cob,
                    slot,
                    layout: cfg.layout,
                    consumer,
                },
                client: SdoClient::new(spec.node, cfg.sdo),
                step: 0,
                started: false,
                done: false,
                tx: [0; 4],
                rx: [0; 8],
                reading: Reading::default(),
                received: false,
                misses: 0,
            };
            if slots.push(s).is_err() {
                return Err(BuildError::TooManyJoints { capacity: N });
            }
        }
        Ok(Cyclic {
            cfg,
            phase: Phase::Idle,
            slots,
            node_joint,
            groups,
            out: heapless::Deque::new(),
            events: heapless::Deque::new(),
            heartbeat: HeartbeatProducer::new(cfg.host, None, Instant::ZERO),
            heartbeat_on: false,
            sync: SyncProducer::new(Instant::ZERO, cfg.period, 0),
            feed: false,
            consumer: HeartbeatConsumer::new(),
            watched: heapless::Vec::new(),
            watch_timeout: Duration::ZERO,
            probe: UnconfiguredProbe::off(),
            cycle: CycleState::Idle,
            grid: Instant::ZERO,
            cycle_sync: false,
            last_sync: Instant::ZERO,
            quiet_until: Instant::ZERO,
            first_error: None,
            counters: Counters::default(),
            rr: 0,
        })
    }

    // ---- queries ------------------------------------------------------------------------

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.slots.len()
    }

    /// The settings.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Joint `j` as given to [`Self::new`].
    pub fn joint(&self, j: usize) -> Option<&JointSpec> {
        self.slots.get(j).map(|s| &s.spec)
    }

    /// Joint index of `node` (`None`: not a joint).
    pub fn joint_of(&self, node: NodeId) -> Option<usize> {
        match self.node_joint[usize::from(node.get())] {
            0 => None,
            j => Some(usize::from(j - 1)),
        }
    }

    /// Encoder counts per revolution of joint `j` (read from 0x2006 during configuration; 1
    /// before).
    pub fn counts_per_rev(&self, j: usize) -> u32 {
        self.slots.get(j).map_or(1, |s| s.counts_per_rev)
    }

    /// The ‰ value sent for `tau` N·m on joint `j`: rounded half away from zero, clamped to
    /// ±[`Self::max_permille`].
    pub fn permille(&self, j: usize, tau: f64) -> i16 {
        self.slots.get(j).map_or(0, |s| {
            profile::permille_from_nm(tau, s.spec.rated_torque)
                .clamp(-s.max_permille, s.max_permille)
        })
    }

    /// The largest ‰ command of joint `j` (the record's torque limit in ‰ of rated torque).
    pub fn max_permille(&self, j: usize) -> i16 {
        self.slots.get(j).map_or(0, |s| s.max_permille)
    }

    /// Joint `j`'s last TPDO.
    pub fn reading(&self, j: usize) -> Reading {
        self.slots.get(j).map_or(Reading::default(), |s| s.reading)
    }

    /// Torque frames per cycle.
    pub fn torque_frames(&self) -> usize {
        self.groups.len()
    }

    /// Counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Next point of the SYNC grid ([`Pace::Grid`]).
    pub fn next_sync(&self) -> Instant {
        self.grid
    }

    /// Running: configured and not stopped (drives enabled or quick-stopped).
    pub fn is_ready(&self) -> bool {
        self.phase == Phase::Ready
    }

    /// A command (configure, quick stop, enable, stop) is running.
    pub fn is_busy(&self) -> bool {
        matches!(self.phase, Phase::Program { .. })
    }

    /// The command running, if any.
    pub fn running(&self) -> Option<Action> {
        match self.phase {
            Phase::Program { action, .. } => Some(action),
            _ => None,
        }
    }

    /// A cycle was commanded and its [`Event::Sampled`] has not come yet.
    pub fn cycle_open(&self) -> bool {
        self.cycle != CycleState::Idle
    }

    // ---- commands -----------------------------------------------------------------------

    /// Configures every joint and enables the drives (module docs); ends with
    /// [`Event::Done`] `{ action: Configure }`. The host heartbeat starts now.
    pub fn configure(&mut self, now: Instant) {
        if self.phase != Phase::Idle {
            return;
        }
        self.heartbeat
            .configure(self.cfg.host, Some(self.cfg.host_heartbeat), now);
        self.heartbeat_on = true;
        let limit = self.cfg.configure_bound;
        self.run(now, Program::Check, Action::Configure, now + limit, limit);
    }

    /// Quick stop without leaving the cycle: on every joint controlword 0x02 (quick stop) then
    /// 0x00 (disable voltage) — the drives disable and brake, NMT stays operational; zero
    /// torques + SYNC every period meanwhile. Within [`Config::stop_bound`].
    pub fn quick_stop(&mut self, now: Instant) {
        if self.phase != Phase::Ready {
            return;
        }
        let limit = self.cfg.stop_bound;
        self.run(
            now,
            Program::QuickStop,
            Action::QuickStop,
            now + limit,
            limit,
        );
    }

    /// Re-enables every drive: disable voltage, fault reset, shutdown → switch on → enable
    /// operation, statusword checked; on failure every joint is disabled again. Within
    /// [`Config::enable_bound`] (+ [`Config::stop_bound`] for disabling again).
    pub fn enable(&mut self, now: Instant) {
        if self.phase != Phase::Ready {
            return;
        }
        let limit = self.cfg.enable_bound;
        self.run(now, Program::Reenable, Action::Enable, now + limit, limit);
    }

    /// Brings the arm to rest: zero torques + SYNC, quick stop, disable voltage, 0x1016:1 = 0 on
    /// every joint, then NMT pre-operational to every joint (also past the bound) and the host
    /// heartbeat stops. Within [`Config::stop_bound`].
    pub fn stop(&mut self, now: Instant) {
        if self.phase != Phase::Ready {
            return;
        }
        let limit = self.cfg.stop_bound;
        self.run(now, Program::Stop, Action::Stop, now + limit, limit);
    }

    /// Ends a running configuration ([`Error::Aborted`]): drives already enabled are disabled
    /// again first. Other commands are not affected.
    pub fn abort(&mut self, now: Instant) {
        if let Phase::Program {
            action: Action::Configure,
            program,
            ..
        } = self.phase
        {
            if program == Program::Disable {
                return;
            }
            self.first_error.get_or_insert(Error::Aborted);
            self.fail_program(now);
        }
    }

    /// Watches the heartbeats of `modules` (node, serial; links included) from `now` on with
    /// consumer time `timeout`; replaces an earlier watch. Modules beyond the capacity are
    /// not watched.
    pub fn watch(&mut self, modules: &[(NodeId, u32)], timeout: Duration, now: Instant) {
        self.consumer.clear();
        self.watched.clear();
        self.watch_timeout = timeout;
        for &(node, serial) in modules {
            if self.watched.iter().any(|w| w.0 == node) {
                continue;
            }
            if self.consumer.watch_from(node, timeout, now).is_ok() {
                let _ = self.watched.push((node, serial));
            }
        }
    }

    /// Probes for modules without node-ID every `period` from `now` on (zero: off) with an
    /// LSS *identify non-configured remote slave* ([`UnconfiguredProbe`]); an answer is
    /// [`Event::UnconfiguredModule`], once per call. The request goes out when a cycle closes
    /// (its TPDOs are in, the bus is quiet until the next period's torque frames), so it never
    /// delays SYNC or a TPDO; no cycles, no probes.
    pub fn probe_unconfigured(&mut self, period: Duration, now: Instant) {
        self.probe.start(period, now);
    }

    /// Modules whose heartbeats are watched ([`Self::watch`]).
    pub fn watched(&self) -> usize {
        self.watched.len()
    }

    /// LSS probes handed out since [`Self::probe_unconfigured`].
    pub fn lss_probes(&self) -> u64 {
        self.probe.sent()
    }

    /// One control period: `tau` (N·m per joint) goes out at once, SYNC follows per `pace`,
    /// the TPDOs are collected; ends with [`Event::Sampled`]. Validates `tau` before queueing
    /// anything.
    pub fn cycle(&mut self, now: Instant, tau: &[f64], pace: Pace) -> Result<(), CommandError> {
        if self.phase != Phase::Ready || self.cycle != CycleState::Idle {
            return Err(CommandError::NotReady);
        }
        if tau.len() != self.slots.len() {
            return Err(CommandError::TorqueLength {
                expected: self.slots.len(),
                got: tau.len(),
            });
        }
        if let Some((j, &value)) = tau.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(CommandError::NonFinite {
                joint: j,
                node: self.slots[j].spec.node,
                value,
            });
        }
        let bits = self.torque_frames_out(|m, j| m.permille(j, tau[j]));
        let earliest = now + self.bus_time(bits);
        let (at, collect) = match pace {
            Pace::Grid => {
                if earliest > self.grid {
                    self.counters.overruns += 1;
                }
                (self.grid.max(earliest), self.cfg.period)
            }
            Pace::Now { collect } => (earliest.max(self.quiet_until), collect),
        };
        self.sync.reschedule(at);
        self.cycle = CycleState::Pending { at, collect };
        Ok(())
    }

    // ---- inputs -------------------------------------------------------------------------

    /// Process a frame from the bus.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        if matches!(self.phase, Phase::Idle | Phase::Failed | Phase::Stopped) {
            return;
        }
        let Some(id) = frame.cob_id() else { return };
        match id {
            0x581..=0x5FF => {
                if let Some(j) = self.joint_of_id(id - 0x580) {
                    let s = &mut self.slots[j];
                    s.client.handle_frame(now, frame, &mut s.rx);
                    self.client_event(now, j);
                    self.after(now);
                }
            }
            0x181..=0x1FF => {
                if let Some(j) = self.joint_of_id(id - 0x180) {
                    self.tpdo(now, j, frame.payload());
                }
            }
            0x701..=0x77F => {
                self.consumer.handle_frame(now, frame);
                self.consumer_events();
            }
            crate::cob::LSS_SLAVE_TO_MASTER => {
                // Only a configured, running arm probes; the probe reports once per start.
                let answered = self.phase == Phase::Ready && self.probe.handle_frame(frame);
                if answered {
                    self.event(Event::UnconfiguredModule);
                }
            }
            0x081..=0x0FF => {
                if let Some((node, emcy)) = Emcy::parse(frame) {
                    let joint = self.joint_of(node);
                    self.event(Event::Emcy { node, joint, emcy });
                }
            }
            _ => {}
        }
    }

    /// Handle passed deadlines (early calls are no-ops).
    pub fn handle_timeout(&mut self, now: Instant) {
        if matches!(self.phase, Phase::Idle | Phase::Failed | Phase::Stopped) {
            return;
        }
        if self.heartbeat_on && self.phase != Phase::Ready {
            self.heartbeat_out(now);
        }
        self.consumer.handle_timeout(now);
        self.consumer_events();
        // SYNC: the feed's or the cycle's.
        if self.feed && self.sync.poll_timeout().is_some_and(|t| now >= t) {
            self.torque_frames_out(|_, _| 0);
            self.sync_out(now);
            self.cycle_sync = false;
        }
        if let CycleState::Pending { at, collect } = self.cycle
            && now >= at
        {
            // Running: the host heartbeat goes out with SYNC when due, not inside the TPDO
            // window, where it would delay the last TPDOs.
            self.heartbeat_out(now);
            self.sync_out(now);
            self.cycle_sync = true;
            self.slots.iter_mut().for_each(|s| s.received = false);
            self.cycle = CycleState::Collecting {
                sync: now,
                until: now + collect,
            };
        }
        if let CycleState::Collecting { until, .. } = self.cycle
            && now >= until
        {
            self.close_cycle(now);
        }
        if let Phase::Program { deadline, .. } = self.phase {
            if now >= deadline {
                return self.bound_passed(now);
            }
            for j in 0..self.slots.len() {
                self.slots[j].client.handle_timeout(now);
                self.client_event(now, j);
                if !matches!(self.phase, Phase::Program { .. }) {
                    break;
                }
            }
            self.after(now);
        }
    }

    // ---- outputs ------------------------------------------------------------------------

    /// Next frame to send: NMT, torques, heartbeat and SYNC first (in the order queued), then
    /// the SDO clients in turn.
    #[must_use]
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        if let Some(f) = self.out.pop_front() {
            return Some(f);
        }
        let n = self.slots.len();
        for i in 0..n {
            let j = (self.rr + i) % n;
            let s = &mut self.slots[j];
            if let Some(f) = s.client.poll_transmit(&s.tx) {
                self.rr = (j + 1) % n;
                return Some(f);
            }
        }
        None
    }

    /// When [`Self::handle_timeout`] should be called next (`None`: nothing is running).
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        if matches!(self.phase, Phase::Idle | Phase::Failed | Phase::Stopped) {
            return None;
        }
        let mut t: Option<Instant> = None;
        let mut take = |x: Option<Instant>| {
            if let Some(x) = x {
                t = Some(t.map_or(x, |t| t.min(x)));
            }
        };
        if self.heartbeat_on && self.phase != Phase::Ready {
            take(self.heartbeat.poll_timeout());
        }
        take(self.consumer.poll_timeout());
        if self.feed {
            take(self.sync.poll_timeout());
        }
        match self.cycle {
            CycleState::Idle => {}
            CycleState::Pending { at, .. } => take(Some(at)),
            CycleState::Collecting { until, .. } => take(Some(until)),
        }
        if let Phase::Program { deadline, .. } = self.phase {
            take(Some(deadline));
            for s in &self.slots {
                take(s.client.poll_timeout());
            }
        }
        t
    }

    /// Next event.
    #[must_use]
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    // ---- internals ----------------------------------------------------------------------

    fn joint_of_id(&self, node: u16) -> Option<usize> {
        match self.node_joint.get(usize::from(node)) {
            Some(&j) if j != 0 => Some(usize::from(j - 1)),
            _ => None,
        }
    }

    fn push(&mut self, f: CanFrame) {
        // Sized for NMT to every node plus a cycle's frames: cannot overflow while the pump
        // drains after every input.
        let _ = self.out.push_back(f);
    }

    fn event(&mut self, e: Event) {
        let _ = self.events.push_back(e);
    }

    fn nmt(&mut self, command: NmtCommand) {
        for j in 0..self.slots.len() {
            let target = self.slots[j].spec.node.get();
            if let Some(f) = (NmtRequest { command, target }).to_frame() {
                self.push(f);
            }
        }
    }

    /// Worst-case bus time of `bits` at the bit rate.
    fn bus_time(&self, bits: u32) -> Duration {
        let us = (u64::from(bits) * 1_000_000).div_ceil(u64::from(self.cfg.bitrate.max(1)));
        Duration::from_micros(us)
    }

    /// Queues the group RPDOs with `permille(self, joint)`; returns their worst-case bits.
    fn torque_frames_out(&mut self, permille: impl Fn(&Self, usize) -> i16) -> u32 {
        let mut bits = 0;
        for g in 0..self.groups.len() {
            let (cob_id, first, len) = self.groups[g];
            let mut p = [0i16; TorqueGroup::JOINTS_PER_FRAME];
            for (k, v) in p.iter_mut().enumerate().take(usize::from(len)) {
                *v = permille(self, usize::from(first) + k);
            }
            if let Some(f) = TorqueGroup::encode(cob_id, &p[..usize::from(len)]) {
                bits += frame_bits(&f, true);
                self.push(f);
            }
        }
        bits
    }

    fn heartbeat_out(&mut self, now: Instant) {
        if !self.heartbeat_on {
            return;
        }
        self.heartbeat.handle_timeout(now, NmtState::Operational);
        if let Some(f) = self.heartbeat.poll_transmit() {
            self.push(f);
        }
    }

    fn sync_out(&mut self, now: Instant) {
        self.sync.handle_timeout(now);
        if let Some(f) = self.sync.poll_transmit() {
            self.push(f);
            self.last_sync = now;
        }
    }

    fn tpdo(&mut self, now: Instant, j: usize, p: &[u8]) {
        let CycleState::Collecting { sync, .. } = self.cycle else {
            if self.phase == Phase::Ready && self.cycle_sync && self.counters.cycles > 0 {
                self.counters.late_tpdos += 1;
            }
            return;
        };
        let want = self.cfg.layout.bytes();
        let s = &mut self.slots[j];
        if p.len() < want || s.received {
            return;
        }
        s.reading.counts = i32::from_le_bytes([p[0], p[1], p[2], p[3]]);
        if want == 8 {
            s.reading.velocity = i32::from_le_bytes([p[4], p[5], p[6], p[7]]);
        }
        s.received = true;
        self.counters.max_collect = self.counters.max_collect.max(now - sync);
        if self.slots.iter().all(|s| s.received) {
            self.close_cycle(now);
        }
    }

    fn close_cycle(&mut self, now: Instant) {
        let CycleState::Collecting { sync, .. } = self.cycle else {
            return;
        };
        if let Some(f) = self.probe.poll_request(now) {
            self.push(f);
        }
        self.cycle = CycleState::Idle;
        self.grid = sync + self.cfg.period;
        self.counters.cycles += 1;
        self.event(Event::Sampled { sync });
        for j in 0..self.slots.len() {
            let s = &mut self.slots[j];
            s.reading.fresh = s.received;
            if s.received {
                s.misses = 0;
                continue;
            }
            s.misses += 1;
            self.counters.missed_tpdos += 1;
            if s.misses > self.cfg.max_consecutive_misses {
                let (node, serial, misses) = (s.spec.node, s.spec.serial, s.misses);
                self.event(Event::TpdoLost {
                    joint: j,
                    node,
                    serial,
                    misses,
                });
            }
        }
    }

    fn serial_of(&self, node: NodeId) -> u32 {
        self.watched
            .iter()
            .find(|w| w.0 == node)
            .map(|w| w.1)
            .or_else(|| self.joint_of(node).map(|j| self.slots[j].spec.serial))
            .unwrap_or(0)
    }

    fn consumer_events(&mut self) {
        while let Some(e) = self.consumer.poll_event() {
            let ev = match e {
                HeartbeatEvent::BootUp(node) => Event::NodeReset {
                    node,
                    serial: self.serial_of(node),
                },
                HeartbeatEvent::Timeout(node) => Event::HeartbeatLost {
                    node,
                    serial: self.serial_of(node),
                    timeout: self.watch_timeout,
                },
                HeartbeatEvent::State(node, state) => {
                    if self.joint_of(node).is_none() || state == NmtState::Operational {
                        continue;
                    }
                    Event::NodeState {
                        node,
                        serial: self.serial_of(node),
                        state,
                    }
                }
            };
            self.event(ev);
        }
    }

    /// Starts `program` on every joint.
    fn run(
        &mut self,
        now: Instant,
        program: Program,
        action: Action,
        deadline: Instant,
        limit: Duration,
    ) {
        self.phase = Phase::Program {
            program,
            action,
            deadline,
            limit,
        };
        if !matches!(program, Program::Check | Program::Setup) && !self.feed {
            // Nodes are started: feed zero torques from now on.
            self.feed = true;
            self.cycle = CycleState::Idle;
            self.sync.reschedule(now);
        }
        for s in self.slots.iter_mut() {
            s.step = 0;
            s.started = false;
            s.done = false;
        }
        self.after(now);
    }

    /// Starts the joints' programs: all at once if the program runs concurrently, else one
    /// joint at a time in chain order ([`Program::concurrent`]).
    fn schedule(&mut self, now: Instant) {
        let Some(program) = self.program() else {
            return;
        };
        if program.concurrent() {
            for j in 0..self.slots.len() {
                if !self.slots[j].started {
                    self.slots[j].started = true;
                    self.start_op(now, j);
                }
            }
            return;
        }
        while !self.slots.iter().any(|s| s.started && !s.done) {
            let Some(j) = self.slots.iter().position(|s| !s.started) else {
                return;
            };
            self.slots[j].started = true;
            self.start_op(now, j);
        }
    }

    fn program(&self) -> Option<Program> {
        match self.phase {
            Phase::Program { program, .. } => Some(program),
            _ => None,
        }
    }

    /// Starts joint `j`'s current step (or marks it done).
    fn start_op(&mut self, now: Instant, j: usize) {
        let Some(program) = self.program() else {
            return;
        };
        let s = &mut self.slots[j];
        let Some(op) = program::op(program, s.step, &s.setup) else {
            s.done = true;
            return;
        };
        // The client is idle here (a finished or cancelled transfer): starting cannot fail.
        let _ = match op {
            Op::Write {
                index,
                sub,
                data,
                len,
            } => {
                s.tx = data;
                s.client
                    .download(now, index, sub, &data[..usize::from(len)], Mode::Segmented)
            }
            Op::Read { index, sub, .. } => s.client.upload(now, index, sub, Mode::Segmented),
        };
    }

    fn client_event(&mut self, now: Instant, j: usize) {
        let Some(program) = self.program() else {
            return;
        };
        let s = &mut self.slots[j];
        let Some(ev) = s.client.poll_event() else {
            return;
        };
        let Some(op) = program::op(program, s.step, &s.setup) else {
            return;
        };
        let (node, serial) = (s.spec.node, s.spec.serial);
        let result = match (ev, op) {
            (ClientEvent::Downloaded { .. }, Op::Write { .. }) => Ok(()),
            (
                ClientEvent::Uploaded { len, .. },
                Op::Read {
                    index,
                    sub,
                    size,
                    check,
                },
            ) => {
                if len != usize::from(size) {
                    Err(Error::Length {
                        node,
                        serial,
                        index,
                        sub,
                        expected: usize::from(size),
                        got: len,
                    })
                } else {
                    let mut b = [0u8; 4];
                    b[..len.min(4)].copy_from_slice(&s.rx[..len.min(4)]);
                    let v = u32::from_le_bytes(b);
                    match check {
                        Read::Status => match refusal_reason(v) {
                            Some(reason) => Err(Error::RecordRefused {
                                node,
                                serial,
                                status: v,
                                reason,
                            }),
                            None => Ok(()),
                        },
                        Read::Serial if v != serial => Err(Error::SerialMismatch {
                            node,
                            expected: serial,
                            found: v,
                        }),
                        Read::Serial => Ok(()),
                        Read::CountsPerRev => {
                            s.counts_per_rev = v.max(1);
                            Ok(())
                        }
                        Read::Statusword => {
                            let sw = v as u16;
                            if crate::cia402::DriveState::from_statusword(sw)
                                == Some(crate::cia402::DriveState::OperationEnabled)
                            {
                                Ok(())
                            } else {
                                Err(Error::NotEnabled {
                                    node,
                                    serial,
                                    statusword: sw,
                                })
                            }
                        }
                    }
                }
            }
            (ClientEvent::Failed { index, sub, error }, op) => Err(Error::Sdo {
                node,
                serial,
                write: matches!(op, Op::Write { .. }),
                index,
                sub,
                error,
            }),
            // Retrying, fallback, or a stale event: the transfer goes on.
            _ => return,
        };
        match result {
            Ok(()) => {
                s.step += 1;
                self.start_op(now, j);
            }
            Err(e) => {
                self.first_error.get_or_insert(e);
                if program.fail_fast() {
                    self.fail_program(now);
                } else {
                    s.done = true;
                }
            }
        }
    }

    /// A fail-fast program failed (or configuration was aborted): cancel the transfers, then
    /// disable the drives if they may be enabled, else report.
    fn fail_program(&mut self, now: Instant) {
        let Phase::Program {
            program, action, ..
        } = self.phase
        else {
            return;
        };
        self.cancel_all();
        match program {
            Program::Enable | Program::Reenable => {
                let limit = self.cfg.stop_bound;
                self.run(now, Program::Disable, action, now + limit, limit);
            }
            _ => self.finish(now, action, program),
        }
    }

    fn cancel_all(&mut self) {
        for s in self.slots.iter_mut() {
            if s.client.is_busy() {
                s.client.cancel(AbortCode::General);
            }
            s.done = true;
        }
    }

    fn bound_passed(&mut self, now: Instant) {
        let Phase::Program {
            program,
            action,
            limit,
            ..
        } = self.phase
        else {
            return;
        };
        if self.first_error.is_none()
            && let Some(s) = self.slots.iter().find(|s| !s.done)
        {
            self.first_error = Some(Error::Timeout {
                action,
                node: s.spec.node,
                serial: s.spec.serial,
                limit,
            });
        }
        if program.fail_fast() {
            self.fail_program(now);
        } else {
            self.cancel_all();
            self.finish(now, action, program);
        }
    }

    /// Moves on once every joint finished the program.
    fn after(&mut self, now: Instant) {
        let Phase::Program {
            program,
            action,
            deadline,
            limit,
        } = self.phase
        else {
            return;
        };
        self.schedule(now);
        if !self.slots.iter().all(|s| s.done) {
            return;
        }
        match (program, self.first_error.is_some()) {
            (Program::Check, false) => {
                self.nmt(NmtCommand::EnterPreOperational);
                self.run(now, Program::Setup, action, deadline, limit);
            }
            (Program::Setup, false) => {
                self.nmt(NmtCommand::Start);
                self.run(now, Program::Enable, action, deadline, limit);
            }
            _ => self.finish(now, action, program),
        }
    }

    /// The command ends: next state, [`Event::Done`].
    fn finish(&mut self, now: Instant, action: Action, program: Program) {
        let error = self.first_error.take();
        if self.feed {
            self.quiet_until = self.last_sync + self.cfg.period;
        }
        self.feed = false;
        match (action, error.is_some()) {
            (Action::Configure, false) => {
                // SYNC on whole multiples of the period of the bus clock (deterministic phase).
                // Not before the feed's TPDOs are in (`quiet_until`).
                let per = self.cfg.period.as_micros().max(1) as u64;
                let base = now.max(self.quiet_until).as_micros();
                self.grid = Instant::from_micros(base.div_ceil(per) * per);
                self.phase = Phase::Ready;
            }
            (Action::Configure, true) => {
                if program == Program::Disable {
                    self.nmt(NmtCommand::EnterPreOperational);
                }
                self.phase = Phase::Failed;
                self.heartbeat_on = false;
                self.consumer.clear();
            }
            (Action::Stop, _) => {
                self.nmt(NmtCommand::EnterPreOperational);
                self.phase = Phase::Stopped;
                self.heartbeat_on = false;
                self.consumer.clear();
            }
            (Action::Enable, _) | (Action::QuickStop, _) => {
                // The grid keeps its phase; its next point is not before the feed's TPDOs.
                if self.grid < self.quiet_until {
                    let per = self.cfg.period.as_micros().max(1) as u64;
                    let k = (self.quiet_until - self.grid).as_micros() as u64;
                    self.grid += Duration::from_micros(k.div_ceil(per) * per);
                }
                self.phase = Phase::Ready;
                if action == Action::Enable {
                    self.slots.iter_mut().for_each(|s| s.misses = 0);
                }
            }
        }
        self.event(Event::Done { action, error });
    }
}
