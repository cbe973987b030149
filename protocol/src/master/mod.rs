//! The CANopen master as one sans-IO state machine (quinn-proto's `Endpoint`/`Connection`
//! shape): frames and time in, frames to send, the next deadline and events out.
//!
//! ```text
//! pump loop (test code, host backend):          Master<N>
//!   frame from the bus  ──────────────────────▶  handle_frame(now, &frame)
//!   deadline passed     ──────────────────────▶  handle_timeout(now)
//!   while let Some(f) = poll_transmit(now)  ◀──  frames to send, in order
//!   sleep until poll_timeout()              ◀──  next deadline
//!   while let Some(e) = poll_event()        ◀──  Assigned / Record / Commissioned / Failed
//! ```
//!
//! The master never reads a clock and has no rule about virtual vs real time: the pump decides
//! what `now` is (virtual time of the simulator, the monotonic clock of a real bus). Nothing is
//! allocated after construction: per node an [`SdoClient`] and a record buffer live in a
//! `heapless::Vec` of capacity `N` (the largest number of modules; 127 fills a CANopen bus),
//! frames and events in small fixed queues ([`TX_QUEUE`], [`EVENT_QUEUE`]: drain
//! `poll_transmit` and `poll_event` after every input, as with the SDO client).
//!
//! # Commissioning ([`Master::commission`])
//!
//! 1. **Reset**: NMT *reset communication* (all nodes), then the LSS un-configure (switch state
//!    global configuration, configure node-ID 0xFF, switch state global waiting) so that modules
//!    configured before lose their node-ID and the chain starts again from the base. The
//!    un-configure's confirmations (one per module it reached) need no waiting: they carry no
//!    node-ID, and only a confirmation echoing k counts for k (next step).
//! 2. **Addressing by chain position** (`protocol::lss` rule 5): *configure node-ID* k goes to
//!    "the one enabled unconfigured module"; its confirmation, which echoes k in byte 3
//!    ([`crate::lss::chain_confirmation`]), is the assignment — node-ID k is the k-th module from
//!    the base. A repeated confirmation of k (a CAN duplicate) is not taken for k+1's. The arming frame (`protocol::lss` rule 7: 0x7E5 without data)
//!    and the next *configure node-ID* k+1 go out at once: module k asserted its chain output
//!    before it answered, and module k+1 is armed by a frame it handles after its input rose.
//! 3. **Per node, concurrently with the addressing of the next ones**: an expedited upload of
//!    the serial number 0x1018:4, then the block upload of the record (0x2000), decoded,
//!    validated and checked against the serial. Up to [`Config::concurrent_uploads`] record
//!    uploads run at once (different COB-IDs, so the bus interleaves them and one module's
//!    latency is another's transfer time); the serial reads always start at once.
//! 4. **End of the chain**: a *configure node-ID* nobody confirms within its window
//!    ([`Config::lss_quiet`] after the bus fell quiet, at most [`Config::lss_timeout`]).
//!    Because a lost confirmation looks the same — and re-sending *configure node-ID* k would
//!    then give k to module k+1, already enabled by module k — the master first asks node k
//!    for its serial: an answer means module k took the node-ID (addressing continues); only
//!    when that SDO transfer fails for good is *configure node-ID* k sent again (up to
//!    [`Config::lss_retries`] times) and after that the chain ends with k − 1 modules.
//! 5. [`Event::Commissioned`] once every record is in; [`Event::Failed`] with a typed [`Error`]
//!    at the first problem (nothing half-applied: the records are only a result after
//!    `Commissioned`).
//! 6. **Configuration** ([`Master::configure`], called by the host after it accepted the
//!    records, e.g. after synthesis): the heartbeat producer time 0x1017 and, if asked, the
//!    consumer entry 0x1016:1 of every node ([`Heartbeats`], expedited SDO downloads, all
//!    nodes at once), then [`Event::Configured`].
//!
//! # Boot-ups: resets and modules that kept a node-ID
//!
//! Every module sends its boot-up when it takes its node-ID; it wins arbitration against the
//! confirmation (0x700 + k < 0x7E4), so it usually arrives first. A second boot-up of an
//! addressed node means it reset ([`Error::NodeReset`]; the host may restart).
//!
//! A boot-up of a node-ID nobody was given yet comes from the reset: that module had a
//! node-ID. The un-configure reaches only modules whose chain input is asserted (the firmware
//! keeps a module in LSS configuration state reachable until it leaves it, so a chain of
//! configured modules from the base is un-configured whole), so a module behind an
//! unconfigured one keeps its node-ID. Such a module ignores *configure node-ID* and may
//! answer the probe of a position that is not its own; addressing around it would end the
//! chain early or place it wrongly. So the master starts an **un-configure round**:
//!
//! 1. the global un-configure (it reaches every module the chain enables now), then — once no
//!    boot-up arrived for [`Config::boot_window`] — an NMT *reset communication*: who still has
//!    a node-ID boots up within the window ([`Event::StaleRound`] counts them);
//! 2. none: addressing starts again from the base as above;
//! 3. some: an LSS-only **walk** — *configure node-ID* 1, 2, … with confirmations and arming
//!    frames, no SDO (stale node-IDs may collide) — until a position nobody confirms: the
//!    first module that kept its node-ID sits there, its input now asserted, and the next
//!    round's un-configure reaches it.
//!
//! Every round must leave fewer configured modules than the one before; otherwise they are
//! out of reach (a chain line stuck low in front of modules configured earlier) and the master
//! fails with [`Error::Unreachable`] naming the position where the walk stopped. A reset
//! boot-up of node-ID 1 is indistinguishable from the base module's addressing boot-up: a
//! module that kept node-ID 1 behind an unconfigured one (and no other) is found only when it
//! answers the serial read of node 1 too ([`Error::SeveralEnabled`] at position 1).
//!
//! # Stuck-high chain line
//!
//! A chain line stuck high enables a second unconfigured module; both take node-ID k, and their
//! LSS answers and boot-ups are identical (they merge on CAN). Their serial numbers differ: both
//! answer the 0x1018:4 read, with different data. On CAN two different frames with one
//! identifier destroy each other until the error counters make one transmitter passive, then
//! both arrive one after the other; on the simulated bus they arrive one after the other at
//! once. Either way, before node k's next response (the record upload's, whose request loses
//! arbitration to them), the master sees a second 0x1018:4 answer with another value on
//! 0x580 + k and fails with [`Error::SeveralEnabled`] naming position k and both serials. This
//! costs no bus time beyond the serial read itself, which doubles as the identity check of the
//! record (CiA 301 0x1018 against the record's identity) and the probe of step 4.
//! Identical repeated answers (the CAN duplicate of a frame whose last EOF bit was disturbed)
//! are not a second module.

pub mod bound;
pub mod cyclic;
#[doc(hidden)]
pub mod fuzz;

use crate::cob::{self, NodeId};
use crate::lss::{FastscanMaster, FastscanResult, UNCONFIGURED, chain_confirmation};
use crate::nmt::{NmtCommand, NmtRequest};
use crate::record::{self, DecodeError, MAX_ENCODED_LEN, ValidationError};
use crate::sdo::AbortCode;
use crate::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;
use crate::wire::lss::LssRequest;
use crate::wire::sdo::{Initiate, SdoResponse};

/// The objects the master reads, from the device profile (0x1018:4 serial, 0x2000 record).
pub use crate::profile::{
    CONSUMER_HEARTBEAT, IDENTITY, IDENTITY_SERIAL, PRODUCER_HEARTBEAT, RECORD,
};

/// Capacity of the transmit queue of NMT and LSS frames (SDO frames come from the clients).
pub const TX_QUEUE: usize = 8;
/// Capacity of the event queue; one input produces at most three events.
pub const EVENT_QUEUE: usize = 8;

/// Commissioning settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Config {
    /// Longest wait for the confirmation of *configure node-ID*, from the moment the frame is
    /// handed out by [`Master::poll_transmit`]. Must cover the queueing behind record uploads
    /// (an LSS frame, 0x7E5, loses arbitration to every SDO frame).
    pub lss_timeout: Duration,
    /// The confirmation window after the bus fell quiet: the wait for a confirmation ends
    /// this long after the *configure node-ID* was handed out or after the last frame received
    /// since (a busy bus may still hold the LSS frame back), whichever is later, and at most
    /// [`Config::lss_timeout`] after it was handed out. Must cover one frame time and a slave's
    /// latency. Equal to `lss_timeout`: a fixed window.
    pub lss_quiet: Duration,
    /// *Configure node-ID* repeats for one position after the probe of node k failed.
    pub lss_retries: u8,
    /// SDO client settings of every node (timeout per frame, retries, block size).
    pub sdo: ClientConfig,
    /// Record uploads running at once (≥ 1).
    pub concurrent_uploads: u8,
    /// Total bound of the whole commissioning, from [`Master::commission`] (and of the
    /// configuration, from [`Master::configure`]).
    pub total_timeout: Duration,
    /// How long a stale-node check (see the module docs, "Modules that kept a node-ID") waits
    /// for boot-ups after its NMT *reset communication* is handed out, extended by this much
    /// after every boot-up.
    pub boot_window: Duration,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            lss_timeout: Duration::from_millis(20),
            lss_quiet: Duration::from_millis(20),
            lss_retries: 1,
            sdo: ClientConfig {
                timeout: Duration::from_millis(20),
                ..ClientConfig::default()
            },
            concurrent_uploads: 127,
            total_timeout: Duration::from_secs(10),
            boot_window: Duration::from_millis(20),
        }
    }
}

/// Why commissioning failed. Every variant names where.
#[derive(Clone, Debug, PartialEq)]
pub enum Error {
    /// Two modules took node-ID `position` at once (different serials answered 0x1018:4): a chain
    /// line is stuck high (or two modules are wired to one enable line).
    SeveralEnabled {
        /// The chain position (node-ID) both took.
        position: NodeId,
        /// The two serials seen.
        serials: [u32; 2],
    },
    /// An SDO transfer failed for good.
    Sdo {
        /// Node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Why.
        error: ClientError,
    },
    /// The 0x1018:4 answer was not a 4-byte value.
    BadSerial {
        /// Node.
        node: NodeId,
        /// Bytes received.
        len: usize,
    },
    /// The record did not decode (version, CRC-32, layout; offsets inside the record).
    RecordDecode {
        /// Node.
        node: NodeId,
        /// Serial from 0x1018:4.
        serial: u32,
        /// Bytes received.
        len: usize,
        /// Why.
        error: DecodeError,
    },
    /// The record decoded but is not valid.
    RecordInvalid {
        /// Node.
        node: NodeId,
        /// Why (names serial, module name and field).
        error: ValidationError,
    },
    /// The record's identity is not the module's 0x1018:4.
    IdentityMismatch {
        /// Node.
        node: NodeId,
        /// Serial from 0x1018:4.
        object_serial: u32,
        /// Serial in the record.
        record_serial: u32,
    },
    /// No module confirmed node-ID 1.
    NoModules,
    /// More modules answered than the master has room for (`N`).
    TooManyModules {
        /// Capacity.
        capacity: usize,
    },
    /// The total bound [`Config::total_timeout`] passed; `position` was being addressed
    /// (`None`: the chain had ended, `node` was still uploading).
    Timeout {
        /// Position being addressed.
        position: Option<NodeId>,
        /// First node whose upload had not finished.
        node: Option<NodeId>,
    },
    /// A node that had booted with its node-ID sent a second boot-up: it reset during
    /// commissioning (power cycle, watchdog, NMT reset from another master).
    NodeReset {
        /// Node.
        node: NodeId,
        /// Its serial, if it was read before.
        serial: Option<u32>,
    },
    /// Modules kept a node-ID from before (they booted at the reset but the LSS un-configure
    /// did not reach them: their chain input is low) and a further un-configure round did not
    /// reach them either: the chain stops at `position` (no module there took a node-ID), and
    /// beyond it sit `count` configured modules, the lowest with node-ID `first`. Typically a
    /// chain line stuck low or broken in front of modules configured by an earlier
    /// commissioning; they cannot be placed in the chain.
    Unreachable {
        /// First chain position no module took.
        position: NodeId,
        /// Lowest node-ID still configured.
        first: NodeId,
        /// Number of node-IDs still configured.
        count: u8,
    },
    /// [`Master::configure`] was called while no commissioned assembly was there.
    NotCommissioned,
    /// Ordered mode: a module not in the given order answered Fastscan (it is left
    /// unconfigured).
    NotInOrder {
        /// Its serial (from its LSS address).
        serial: u32,
    },
    /// Ordered mode: a serial of the given order was not found on the bus.
    MissingSerial {
        /// The serial.
        serial: u32,
        /// Its position in the order (node-ID it would have taken).
        position: NodeId,
    },
    /// Ordered mode: a second module with a serial already configured answered Fastscan.
    DuplicateSerial {
        /// The serial.
        serial: u32,
    },
    /// Ordered mode: the Fastscan of the module for `position` lost its answers (the module
    /// went away mid-scan) at every attempt.
    FastscanLost {
        /// Modules configured so far + 1.
        position: u8,
    },
    /// [`Master::abort`] was called.
    Aborted,
}

/// What the master reports.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// The module at chain position `node` (1 = next to the base) took node-ID `node`.
    Assigned {
        /// Node-ID = chain position.
        node: NodeId,
    },
    /// Node `node`'s record is in, decoded, valid and its identity matches 0x1018:4
    /// ([`Master::record`] has the bytes).
    Record {
        /// Node.
        node: NodeId,
        /// Serial number.
        serial: u32,
        /// Encoded length, bytes.
        len: usize,
    },
    /// Commissioning finished: `count` modules, node-IDs 1..=count in chain order.
    Commissioned {
        /// Number of modules.
        count: u8,
    },
    /// An SDO transfer of node `node` is restarted after a timeout or CRC error (`attempt`
    /// counts from 1).
    Retrying {
        /// Node.
        node: NodeId,
        /// Object index.
        index: u16,
        /// Retry number.
        attempt: u8,
    },
    /// Node `node` refused a block upload; a segmented upload is used.
    FellBack {
        /// Node.
        node: NodeId,
        /// Object index.
        index: u16,
    },
    /// Modules kept a node-ID although the un-configure was sent (see the module docs,
    /// "Modules that kept a node-ID"): `count` of them; an un-configure round starts.
    StaleRound {
        /// Configured nodes found by the check.
        count: u8,
    },
    /// [`Master::configure`] finished: the heartbeat objects of `count` nodes are written.
    Configured {
        /// Number of modules.
        count: u8,
    },
    /// Commissioning (or the configuration) ended with an error.
    Failed(Error),
}

/// What [`Master::configure`] writes to every node (expedited SDO downloads, in this order).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Heartbeats {
    /// Producer heartbeat time 0x1017, ms (`None`: left as is).
    pub producer_ms: Option<u16>,
    /// Consumer entry 0x1016:1: (node-ID of the host's heartbeat, timeout ms).
    pub consumer: Option<(u8, u16)>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Step {
    /// Reading 0x1018:4.
    Serial,
    /// Serial known, record upload not started yet (concurrency limit).
    Queued,
    /// Uploading 0x2000.
    Record,
    /// Record in.
    Done,
    /// Writing 0x1017.
    Producer,
    /// Writing 0x1016:1.
    Consumer,
}

#[derive(Clone, Debug)]
struct Slot {
    client: SdoClient,
    step: Step,
    /// Confirmed by LSS (or by answering the probe of an unconfirmed position).
    assigned: bool,
    serial: Option<u32>,
    len: usize,
    buf: [u8; MAX_ENCODED_LEN],
    /// Data of the running download.
    tx: [u8; 4],
    /// The serial read is the probe of an unconfirmed position ([`Master::probe_sdo`]: one
    /// attempt, bounded by the LSS timeout), not a transfer with retries.
    probe: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    Idle,
    /// Waiting for the confirmation of *configure node-ID* `k` (`deadline` set once the frame
    /// was handed out).
    Configure {
        k: u8,
        attempt: u8,
        deadline: Option<Instant>,
    },
    /// No confirmation for `k`: probing node `k` with the serial read.
    Probe {
        k: u8,
        attempt: u8,
    },
    /// The chain ended with `count` modules; uploads finishing.
    Finishing {
        count: u8,
    },
    /// Stale-node check: the un-configure sent, waiting until the bus was free of boot-ups for
    /// [`Config::boot_window`] (`collecting` false), then the NMT reset communication sent,
    /// collecting boot-ups until `deadline` (each set once the frames are handed out).
    StaleCheck {
        deadline: Option<Instant>,
        collecting: bool,
    },
    /// Ordered mode: Fastscan running (`started` once the queued frames are handed out).
    Scan {
        started: bool,
        attempt: u8,
    },
    /// Ordered mode: *configure node-ID* `node` sent to the module Fastscan selected.
    OrderedConfigure {
        node: u8,
        deadline: Option<Instant>,
    },
    /// Writing the heartbeat objects of `count` nodes.
    Configuring {
        count: u8,
    },
    Done,
    Failed,
}

/// The master of one bus, for up to `N` modules.
#[derive(Clone, Debug)]
pub struct Master<const N: usize> {
    cfg: Config,
    state: State,
    slots: heapless::Vec<Slot, N>,
    out: heapless::Deque<CanFrame, TX_QUEUE>,
    /// A *configure node-ID* or the stale check's reset is queued: its deadline starts when
    /// the transmit queue has been handed out.
    window_queued: bool,
    events: heapless::Deque<Event, EVENT_QUEUE>,
    rr: usize,
    deadline: Option<Instant>,
    /// LSS-only chain walk of an un-configure round (no SDO: stale node-IDs may collide).
    walk: bool,
    /// Node-IDs (bit n − 1) whose boot-up the stale check saw.
    stale: u128,
    /// The previous round's `stale`, to require progress.
    prev_stale: Option<u128>,
    /// Stale-node checks started.
    rounds: u8,
    /// Addressed nodes (bit n − 1) whose boot-up was seen.
    booted: u128,
    /// A boot-up of the position being addressed arrived before its confirmation.
    early_boot: Option<u8>,
    /// Where the last walk stopped (the first position no module took).
    walk_end: u8,
    /// Latest end of the running confirmation window (handed out + `lss_timeout`).
    configure_cap: Option<Instant>,
    heartbeats: Heartbeats,
    /// Ordered mode: the serials, base first (node-ID k for the k-th).
    order: heapless::Vec<u32, N>,
    /// Ordered mode: node-IDs configured (bit n − 1).
    taken: u128,
    fastscan: FastscanMaster,
}

impl<const N: usize> Default for Master<N> {
    fn default() -> Self {
        Self::new()
    }
}

fn bit(n: u8) -> u128 {
    1u128 << (n.saturating_sub(1) & 127)
}

impl<const N: usize> Master<N> {
    /// An idle master.
    pub fn new() -> Self {
        Master {
            cfg: Config::default(),
            state: State::Idle,
            slots: heapless::Vec::new(),
            out: heapless::Deque::new(),
            window_queued: false,
            events: heapless::Deque::new(),
            rr: 0,
            deadline: None,
            walk: false,
            stale: 0,
            prev_stale: None,
            rounds: 0,
            booted: 0,
            early_boot: None,
            walk_end: 0,
            configure_cap: None,
            heartbeats: Heartbeats::default(),
            order: heapless::Vec::new(),
            taken: 0,
            fastscan: FastscanMaster::new(Duration::from_millis(20)),
        }
    }

    /// Start commissioning (restarts a running one; its SDO transfers are dropped).
    pub fn commission(&mut self, now: Instant, cfg: Config) {
        self.cfg = Config {
            concurrent_uploads: cfg.concurrent_uploads.max(1),
            ..cfg
        };
        self.slots.clear();
        self.out.clear();
        self.events.clear();
        self.rr = 0;
        self.walk = false;
        self.stale = 0;
        self.prev_stale = None;
        self.rounds = 0;
        self.booted = 0;
        self.early_boot = None;
        self.order.clear();
        self.taken = 0;
        self.deadline = Some(now + cfg.total_timeout);
        self.reset_communication();
        self.unconfigure();
        self.configure_node_id(1, 0);
    }

    /// Start commissioning **without chain lines** (every module enabled): node-ID k goes to
    /// the module whose serial is `order[k − 1]` (base first). After the reset and the
    /// un-configure, Fastscan ([`FastscanMaster`], one probe window = [`Config::lss_timeout`])
    /// finds one unconfigured module at a time and puts it into LSS configuration state; it is
    /// given the node-ID of its serial's place in `order` and switched to waiting (it boots up;
    /// the other modules were left alone by `protocol::lss` rule 6). When Fastscan finds
    /// nobody, every serial of `order` must have been found ([`Error::MissingSerial`] names the
    /// first that was not); a module not in the order is [`Error::NotInOrder`]. Then serial
    /// reads and record uploads of nodes 1..=len as in chain mode. More serials than `N` is
    /// [`Error::TooManyModules`].
    pub fn commission_ordered(&mut self, now: Instant, cfg: Config, order: &[u32]) {
        self.commission(now, cfg);
        self.out.clear();
        self.window_queued = false;
        self.reset_communication();
        self.unconfigure();
        if order.len() > N.min(127) || self.order.extend_from_slice(order).is_err() {
            self.state = State::Scan {
                started: true,
                attempt: 0,
            };
            return self.fail(Error::TooManyModules { capacity: N });
        }
        self.fastscan = FastscanMaster::new(cfg.lss_timeout);
        self.state = State::Scan {
            started: false,
            attempt: 0,
        };
    }

    /// Ordered mode: Fastscan's result.
    fn scanned(&mut self, now: Instant, r: FastscanResult, attempt: u8) {
        match r {
            FastscanResult::NoSlave => {
                let missing = self
                    .order
                    .iter()
                    .enumerate()
                    .find(|(i, _)| self.taken & (1u128 << i) == 0);
                if let Some((i, &serial)) = missing {
                    let position = u8::try_from(i + 1).ok().and_then(NodeId::new);
                    return self.fail(Error::MissingSerial {
                        serial,
                        position: position.unwrap_or(NODE_1),
                    });
                }
                let count = u8::try_from(self.order.len()).unwrap_or(0);
                if count == 0 {
                    return self.fail(Error::NoModules);
                }
                for k in 1..=count {
                    if !self.open_slot(now, k, true) {
                        return;
                    }
                }
                self.state = State::Finishing { count };
            }
            FastscanResult::Found(address) => {
                let Some(i) = self.order.iter().position(|s| *s == address.serial) else {
                    // Leave it unconfigured and out of configuration state.
                    self.lss(LssRequest::SwitchGlobal {
                        configuration: false,
                    });
                    return self.fail(Error::NotInOrder {
                        serial: address.serial,
                    });
                };
                if self.taken & (1u128 << i) != 0 {
                    self.lss(LssRequest::SwitchGlobal {
                        configuration: false,
                    });
                    return self.fail(Error::DuplicateSerial {
                        serial: address.serial,
                    });
                }
                let node = u8::try_from(i + 1).unwrap_or(UNCONFIGURED);
                self.lss(LssRequest::ConfigureNodeId { node_id: node });
                self.window_queued = true;
                self.state = State::OrderedConfigure {
                    node,
                    deadline: None,
                };
            }
            FastscanResult::Lost => {
                if attempt < self.cfg.lss_retries {
                    self.state = State::Scan {
                        started: false,
                        attempt: attempt + 1,
                    };
                } else {
                    let position = u8::try_from(self.taken.count_ones() + 1).unwrap_or(0);
                    self.fail(Error::FastscanLost { position });
                }
            }
        }
    }

    /// Write the heartbeat objects ([`Heartbeats`]) of every commissioned node; ends with
    /// [`Event::Configured`] or [`Event::Failed`] (a boot-up of a node is [`Error::NodeReset`]
    /// here too). Only after [`Event::Commissioned`]; otherwise [`Error::NotCommissioned`].
    pub fn configure(&mut self, now: Instant, heartbeats: Heartbeats) {
        let count = match u8::try_from(self.slots.len()) {
            Ok(c) if self.state == State::Done && c > 0 => c,
            _ => {
                self.state = State::Configuring { count: 0 };
                return self.fail(Error::NotCommissioned);
            }
        };
        self.heartbeats = heartbeats;
        self.deadline = Some(now + self.cfg.total_timeout);
        self.state = State::Configuring { count };
        for i in 0..self.slots.len() {
            self.next_download(now, i, Step::Done);
        }
        self.after(now);
    }

    /// Starts the download after `from` for slot `i` (or marks it done).
    fn next_download(&mut self, now: Instant, i: usize, from: Step) {
        let hb = self.heartbeats;
        let Some(s) = self.slots.get_mut(i) else {
            return;
        };
        let mut step = from;
        loop {
            step = match step {
                Step::Done => Step::Producer,
                Step::Producer => Step::Consumer,
                _ => {
                    s.step = Step::Done;
                    return;
                }
            };
            let (index, sub, len) = match step {
                Step::Producer => match hb.producer_ms {
                    Some(ms) => {
                        s.tx[..2].copy_from_slice(&ms.to_le_bytes());
                        (PRODUCER_HEARTBEAT, 0, 2)
                    }
                    None => continue,
                },
                _ => match hb.consumer {
                    Some((host, ms)) => {
                        let v = (u32::from(host) << 16) | u32::from(ms);
                        s.tx = v.to_le_bytes();
                        (CONSUMER_HEARTBEAT, 1, 4)
                    }
                    None => continue,
                },
            };
            s.step = step;
            let data = s.tx;
            // The client is idle here (its last transfer ended): starting cannot fail.
            let _ = s
                .client
                .download(now, index, sub, &data[..len], Mode::Segmented);
            return;
        }
    }

    /// Stop: SDO transfers are aborted (their abort frames still come out of
    /// [`Master::poll_transmit`]), [`Event::Failed`] with [`Error::Aborted`].
    pub fn abort(&mut self) {
        if matches!(self.state, State::Idle | State::Done | State::Failed) {
            return;
        }
        self.fail(Error::Aborted);
    }

    /// Is the master assigning node-IDs (reset, chain walk, un-configure rounds, Fastscan)?
    /// After that only uploads (or, in [`Master::configure`], downloads) are running.
    pub fn is_addressing(&self) -> bool {
        matches!(
            self.state,
            State::Configure { .. }
                | State::Probe { .. }
                | State::StaleCheck { .. }
                | State::Scan { .. }
                | State::OrderedConfigure { .. }
        )
    }

    /// Is [`Master::configure`] running?
    pub fn is_configuring(&self) -> bool {
        matches!(self.state, State::Configuring { .. })
    }

    /// Is commissioning (or the configuration) running?
    pub fn is_busy(&self) -> bool {
        !matches!(self.state, State::Idle | State::Done | State::Failed)
    }

    /// Node `node`'s encoded record, once uploaded and valid.
    pub fn record(&self, node: NodeId) -> Option<&[u8]> {
        let s = self.slots.get(usize::from(node.get()) - 1)?;
        (s.len > 0 && matches!(s.step, Step::Done | Step::Producer | Step::Consumer))
            .then(|| &s.buf[..s.len])
    }

    /// Node `node`'s serial number (0x1018:4), once read.
    pub fn serial(&self, node: NodeId) -> Option<u32> {
        self.slots.get(usize::from(node.get()) - 1)?.serial
    }

    fn push(&mut self, f: CanFrame) {
        // The queue holds at most the reset's 5 frames + one configure node-ID.
        let _ = self.out.push_back(f);
    }

    fn lss(&mut self, r: LssRequest) {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        if let Some(f) = CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &b) {
            self.push(f);
        }
    }

    fn reset_communication(&mut self) {
        if let Some(f) = (NmtRequest {
            command: NmtCommand::ResetCommunication,
            target: 0,
        })
        .to_frame()
        {
            self.push(f);
        }
    }

    /// The global LSS un-configure: switch state global configuration, configure node-ID
    /// 0xFF, switch state global waiting.
    fn unconfigure(&mut self) {
        self.lss(LssRequest::SwitchGlobal {
            configuration: true,
        });
        self.lss(LssRequest::ConfigureNodeId {
            node_id: UNCONFIGURED,
        });
        self.lss(LssRequest::SwitchGlobal {
            configuration: false,
        });
    }

    fn event(&mut self, e: Event) {
        let _ = self.events.push_back(e);
    }

    fn configure_node_id(&mut self, k: u8, attempt: u8) {
        self.lss(LssRequest::ConfigureNodeId { node_id: k });
        self.window_queued = true;
        self.state = State::Configure {
            k,
            attempt,
            deadline: None,
        };
    }

    /// Starts an un-configure round (module docs, "Modules that kept a node-ID"): the SDO
    /// transfers are dropped (the NMT reset resets the servers), every module the chain now
    /// enables is un-configured, and an NMT *reset communication* shows who still has a
    /// node-ID.
    fn stale_round(&mut self) {
        if usize::from(self.rounds) > N + 1 {
            let position = match self.state {
                State::Configure { k, .. } | State::Probe { k, .. } => k,
                _ => 1,
            };
            return self.fail(Error::Unreachable {
                position: NodeId::new(position).unwrap_or(NODE_1),
                first: NodeId::new(lowest(self.stale)).unwrap_or(NODE_1),
                count: count(self.stale),
            });
        }
        self.rounds += 1;
        self.slots.clear();
        self.out.clear();
        self.booted = 0;
        self.early_boot = None;
        self.stale = 0;
        self.unconfigure();
        self.window_queued = true;
        self.state = State::StaleCheck {
            deadline: None,
            collecting: false,
        };
    }

    /// The stale check's window passed.
    fn stale_checked(&mut self) {
        let walk_end = self.walk_end;
        if self.stale != 0 {
            if let Some(prev) = self.prev_stale
                && (self.stale & !prev != 0 || self.stale == prev)
            {
                return self.fail(Error::Unreachable {
                    position: NodeId::new(walk_end).unwrap_or(NODE_1),
                    first: NodeId::new(lowest(self.stale)).unwrap_or(NODE_1),
                    count: count(self.stale),
                });
            }
            self.event(Event::StaleRound {
                count: count(self.stale),
            });
        }
        self.prev_stale = Some(self.stale);
        self.walk = self.stale != 0;
        self.configure_node_id(1, 0);
    }

    fn fail(&mut self, e: Error) {
        for s in self.slots.iter_mut() {
            if s.client.is_busy() {
                s.client.cancel(AbortCode::General);
            }
        }
        self.state = State::Failed;
        self.deadline = None;
        self.window_queued = false;
        self.event(Event::Failed(e));
    }

    /// The SDO settings of a probe (end of the chain, or a lost confirmation): one attempt,
    /// waiting no longer than an LSS confirmation ([`Config::lss_timeout`]) or an SDO answer.
    /// A probe that nobody answers is the common case — the end of every chain — so it must be
    /// cheap; a lost answer is caught by what follows: *configure node-ID* k is sent again, and
    /// if module k did have node-ID k, module k + 1 takes it too and the two serial answers on
    /// 0x580 + k fail the run with [`Error::SeveralEnabled`] (never a silent misplacement).
    fn probe_sdo(&self) -> ClientConfig {
        ClientConfig {
            timeout: self.cfg.sdo.timeout.min(self.cfg.lss_timeout),
            retries: 0,
            ..self.cfg.sdo
        }
    }

    /// Creates the slot of node `k` (= slots.len() + 1) and starts its serial read.
    fn open_slot(&mut self, now: Instant, k: u8, assigned: bool) -> bool {
        let Some(node) = NodeId::new(k) else {
            return false;
        };
        if usize::from(k) != self.slots.len() + 1 {
            return usize::from(k) <= self.slots.len();
        }
        let probe = !assigned;
        let sdo = if probe {
            self.probe_sdo()
        } else {
            self.cfg.sdo
        };
        let mut client = SdoClient::new(node, sdo);
        // A fresh client is idle: starting cannot fail.
        let _ = client.upload(now, IDENTITY, IDENTITY_SERIAL, Mode::Segmented);
        let slot = Slot {
            probe,
            client,
            step: Step::Serial,
            assigned,
            serial: None,
            len: 0,
            buf: [0; MAX_ENCODED_LEN],
            tx: [0; 4],
        };
        if self.slots.push(slot).is_err() {
            self.fail(Error::TooManyModules { capacity: N });
            return false;
        }
        true
    }

    fn assigned(&mut self, now: Instant, k: u8) {
        let Some(node) = NodeId::new(k) else { return };
        if self.walk {
            // Un-configure round: LSS only.
            return self.next_position(node);
        }
        if !self.open_slot(now, k, true) {
            return;
        }
        // The module sends its confirmation and its boot-up at once; the boot-up (0x700 + k)
        // wins arbitration against the confirmation (0x7E4), so it usually came first.
        if self.early_boot.take() == Some(k) {
            self.booted |= bit(k);
        }
        if let Some(s) = self.slots.get_mut(usize::from(k) - 1) {
            s.assigned = true;
        }
        self.next_position(node);
    }

    /// Position `node` has its node-ID: report it, then address the next position (or, after
    /// node-ID 127, finish).
    fn next_position(&mut self, node: NodeId) {
        if !self.walk {
            self.event(Event::Assigned { node });
        }
        let k = node.get();
        if k >= 127 {
            if self.walk {
                self.walk_end = 127;
                return self.stale_round();
            }
            self.state = State::Finishing { count: k };
        } else {
            self.arm();
            self.configure_node_id(k + 1, 0);
        }
    }

    /// The arming frame of `protocol::lss` rule 7: 0x7E5 without data.
    fn arm(&mut self) {
        if let Some(f) = CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &[]) {
            self.push(f);
        }
    }

    fn chain_ended(&mut self, count: u8) {
        if count == 0 {
            return self.fail(Error::NoModules);
        }
        // Drop a probe slot of the position that did not answer.
        self.slots.truncate(usize::from(count));
        self.state = State::Finishing { count };
    }

    /// An NMT boot-up of node `n`.
    fn boot_up(&mut self, now: Instant, n: u8) {
        match self.state {
            State::StaleCheck {
                deadline,
                collecting,
            } => {
                // Boot-ups before the check's reset was handed out are the earlier reset's.
                if deadline.is_some() {
                    if collecting {
                        self.stale |= bit(n);
                    }
                    self.state = State::StaleCheck {
                        deadline: Some(now + self.cfg.boot_window),
                        collecting,
                    };
                }
                return;
            }
            // The walk's own boot-ups.
            _ if self.walk => return,
            // Ordered mode, addressing: the boot-ups of configured modules (others come from
            // the reset).
            State::Scan { .. } | State::OrderedConfigure { .. } => {
                if self.taken & bit(n) != 0 {
                    if self.booted & bit(n) != 0 {
                        if let Some(node) = NodeId::new(n) {
                            self.fail(Error::NodeReset { node, serial: None });
                        }
                        return;
                    }
                    self.booted |= bit(n);
                }
                return;
            }
            _ => {}
        }
        let i = usize::from(n) - 1;
        if let Some(s) = self.slots.get(i)
            && s.assigned
        {
            if self.booted & bit(n) != 0 {
                let (node, serial) = (s.client.node(), s.serial);
                return self.fail(Error::NodeReset { node, serial });
            }
            self.booted |= bit(n);
            self.resend_serial_read(now, i);
            return;
        }
        self.resend_serial_read(now, i);
        match self.state {
            // The boot-up of the module being addressed: it wins arbitration against its
            // confirmation, so it comes first (or the confirmation was lost: the probe
            // settles it). A reset boot-up of a module that kept node-ID k would look the
            // same; see the module docs.
            State::Configure { k, .. } | State::Probe { k, .. } if k == n => {
                self.early_boot = Some(n);
            }
            // A node nobody addressed booted: it had a node-ID at the reset. Whether the
            // un-configure reached it only a check can tell.
            State::Configure { .. } | State::Probe { .. } | State::Finishing { .. } => {
                self.stale_round();
            }
            // After the records are in, a boot-up of an unknown node-ID is a module that was
            // not part of the chain: reported like a reset.
            _ => {
                if let Some(node) = NodeId::new(n) {
                    self.fail(Error::NodeReset { node, serial: None });
                }
            }
        }
    }

    /// The first boot-up of the node of slot `i` came after its serial read was sent (a late
    /// answer: the confirmation window ran out and the probe went out, or the module was slow
    /// to boot). A module's SDO server starts with its boot-up, so a request that reached it
    /// before was dropped: send it again now instead of waiting out the SDO timeout. (Its
    /// answer cannot be on the way already: the module answers only after its boot-up, and the
    /// answer, 0x580 + k, wins arbitration against the boot-up, 0x700 + k.)
    fn resend_serial_read(&mut self, now: Instant, i: usize) {
        let sdo = self.cfg.sdo;
        if let Some(s) = self.slots.get_mut(i)
            && s.step == Step::Serial
            && s.serial.is_none()
        {
            let node = s.client.node();
            s.client = SdoClient::new(node, sdo);
            s.probe = false;
            // A fresh client is idle: starting cannot fail.
            let _ = s
                .client
                .upload(now, IDENTITY, IDENTITY_SERIAL, Mode::Segmented);
        }
    }

    /// Process a frame from the bus.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        if !self.is_busy() {
            return;
        }
        let Some(id) = frame.cob_id() else { return };
        // The bus is busy: a queued configure node-ID may still be held back.
        if let State::Configure {
            k,
            attempt,
            deadline: Some(d),
        } = self.state
            && let Some(cap) = self.configure_cap
        {
            let later = (now + self.cfg.lss_quiet).min(cap);
            if later > d {
                self.state = State::Configure {
                    k,
                    attempt,
                    deadline: Some(later),
                };
            }
        }
        if id == cob::LSS_SLAVE_TO_MASTER {
            match self.state {
                State::Configure { k, .. } if frame.payload() == chain_confirmation(k) => {
                    self.window_queued = false;
                    self.assigned(now, k);
                }
                // The confirmation came after its window, while node k is being probed: it is
                // the assignment all the same (the probe's serial read goes on as node k's).
                State::Probe { k, .. } if frame.payload() == chain_confirmation(k) => {
                    self.assigned(now, k);
                }
                State::Scan { started: true, .. } => self.fastscan.handle_frame(now, frame),
                State::OrderedConfigure {
                    node,
                    deadline: Some(_),
                } if frame.payload().get(..2) == Some(&[0x11, 0][..]) => {
                    // Configured: back to waiting (it activates the node-ID, boots up), then
                    // the next Fastscan.
                    self.taken |= bit(node);
                    self.lss(LssRequest::SwitchGlobal {
                        configuration: false,
                    });
                    if let Some(n) = NodeId::new(node) {
                        self.event(Event::Assigned { node: n });
                    }
                    self.state = State::Scan {
                        started: false,
                        attempt: 0,
                    };
                }
                _ => {}
            }
        } else if (0x701..=0x77F).contains(&id) && frame.payload() == [0] {
            if let Ok(n) = u8::try_from(id - 0x700) {
                self.boot_up(now, n);
            }
        } else if (0x581..=0x5FF).contains(&id) {
            let i = usize::from(id - 0x581);
            if i < self.slots.len() {
                self.sdo_frame(now, i, frame);
            }
        }
        self.after(now);
    }

    fn sdo_frame(&mut self, now: Instant, i: usize, frame: &CanFrame) {
        let Some(s) = self.slots.get_mut(i) else {
            return;
        };
        // A second module answering as this node: a different serial on the same channel.
        if let (
            Some(first),
            Ok(SdoResponse::InitiateUpload {
                index: IDENTITY,
                sub: IDENTITY_SERIAL,
                kind: Initiate::Expedited { len: 4, data },
            }),
        ) = (s.serial, SdoResponse::parse(frame.payload()))
        {
            let other = u32::from_le_bytes(data);
            if other != first {
                let position = s.client.node();
                return self.fail(Error::SeveralEnabled {
                    position,
                    serials: [first, other],
                });
            }
        }
        s.client.handle_frame(now, frame, &mut s.buf);
        self.client_events(now, i);
    }

    fn client_events(&mut self, now: Instant, i: usize) {
        let Some(s) = self.slots.get_mut(i) else {
            return;
        };
        let node = s.client.node();
        let Some(ev) = s.client.poll_event() else {
            return;
        };
        match ev {
            ClientEvent::Uploaded {
                index: IDENTITY,
                sub: IDENTITY_SERIAL,
                len,
            } if s.step == Step::Serial => {
                if len != 4 {
                    return self.fail(Error::BadSerial { node, len });
                }
                let serial = u32::from_le_bytes([s.buf[0], s.buf[1], s.buf[2], s.buf[3]]);
                s.serial = Some(serial);
                s.step = Step::Queued;
                if core::mem::replace(&mut s.probe, false) {
                    // The record upload gets the transfer settings (the client is idle now).
                    s.client = SdoClient::new(node, self.cfg.sdo);
                }
                let was_assigned = core::mem::replace(&mut s.assigned, true);
                if !was_assigned
                    && let State::Probe { k, .. } = self.state
                    && k == node.get()
                {
                    // The probe answered: the module took the node-ID, its confirmation was
                    // lost (and its boot-up, if one came first, was the addressing's).
                    if self.early_boot.take() == Some(k) {
                        self.booted |= bit(k);
                    }
                    self.next_position(node);
                }
            }
            ClientEvent::Uploaded {
                index: RECORD, len, ..
            } if s.step == Step::Record => {
                let serial = s.serial.unwrap_or(0);
                let rec = match record::decode(&s.buf[..len]) {
                    Ok(r) => r,
                    Err(error) => {
                        return self.fail(Error::RecordDecode {
                            node,
                            serial,
                            len,
                            error,
                        });
                    }
                };
                if let Err(error) = record::validate(&rec) {
                    return self.fail(Error::RecordInvalid { node, error });
                }
                if rec.identity.serial != serial {
                    return self.fail(Error::IdentityMismatch {
                        node,
                        object_serial: serial,
                        record_serial: rec.identity.serial,
                    });
                }
                s.len = len;
                s.step = Step::Done;
                self.event(Event::Record { node, serial, len });
            }
            ClientEvent::Downloaded { .. } if matches!(s.step, Step::Producer | Step::Consumer) => {
                let from = s.step;
                self.next_download(now, i, from);
            }
            ClientEvent::Failed { index, sub, error } => {
                if let State::Probe { k, attempt } = self.state
                    && k == node.get()
                    && s.step == Step::Serial
                    && !s.assigned
                {
                    // Nobody has node-ID k: configure it again, or the chain ends.
                    self.slots.truncate(usize::from(k) - 1);
                    if attempt < self.cfg.lss_retries {
                        self.configure_node_id(k, attempt + 1);
                    } else {
                        self.chain_ended(k - 1);
                    }
                    return;
                }
                if s.probe && s.step == Step::Serial && s.assigned {
                    // The probe of a position whose confirmation came late: node k is there,
                    // read its serial as a transfer (with retries).
                    return self.resend_serial_read(now, i);
                }
                self.fail(Error::Sdo {
                    node,
                    index,
                    sub,
                    error,
                });
            }
            ClientEvent::Retrying { index, attempt, .. } => {
                self.event(Event::Retrying {
                    node,
                    index,
                    attempt,
                });
            }
            ClientEvent::FellBackToSegmented { index, .. } => {
                self.event(Event::FellBack { node, index });
            }
            // A stale event: nothing to do.
            _ => {}
        }
    }

    /// Starts queued record uploads within the concurrency limit; finishes when all are in.
    fn after(&mut self, now: Instant) {
        if !self.is_busy() {
            return;
        }
        if let State::Configuring { count } = self.state {
            if self.slots.iter().all(|s| s.step == Step::Done) {
                self.state = State::Done;
                self.deadline = None;
                self.event(Event::Configured { count });
            }
            return;
        }
        let running = self.slots.iter().filter(|s| s.step == Step::Record).count();
        let mut free = usize::from(self.cfg.concurrent_uploads).saturating_sub(running);
        for s in self.slots.iter_mut() {
            if free == 0 {
                break;
            }
            if s.step == Step::Queued {
                let _ = s.client.upload(now, RECORD, 0, Mode::Block);
                s.step = Step::Record;
                free -= 1;
            }
        }
        if let State::Finishing { count } = self.state
            && self.slots.iter().all(|s| s.step == Step::Done)
        {
            self.state = State::Done;
            self.deadline = None;
            self.event(Event::Commissioned { count });
        }
    }

    /// Handle passed deadlines (early calls are no-ops).
    pub fn handle_timeout(&mut self, now: Instant) {
        if !self.is_busy() {
            return;
        }
        if self.deadline.is_some_and(|d| now >= d) {
            let position = match self.state {
                State::Configure { k, .. } | State::Probe { k, .. } => NodeId::new(k),
                _ => None,
            };
            let node = self
                .slots
                .iter()
                .find(|s| s.step != Step::Done)
                .map(|s| s.client.node());
            return self.fail(Error::Timeout { position, node });
        }
        if let State::Scan {
            started: true,
            attempt,
        } = self.state
        {
            self.fastscan.handle_timeout(now);
            if let Some(r) = self.fastscan.poll_result() {
                self.scanned(now, r, attempt);
            }
            return;
        }
        if let State::OrderedConfigure {
            node,
            deadline: Some(d),
        } = self.state
            && now >= d
        {
            return self.fail(Error::Timeout {
                position: NodeId::new(node),
                node: None,
            });
        }
        if let State::StaleCheck {
            deadline: Some(d),
            collecting,
        } = self.state
            && now >= d
        {
            if collecting {
                return self.stale_checked();
            }
            // The bus is quiet: who still has a node-ID boots up at the reset.
            self.reset_communication();
            self.window_queued = true;
            self.state = State::StaleCheck {
                deadline: None,
                collecting: true,
            };
            return;
        }
        if let State::Configure {
            k,
            attempt,
            deadline: Some(d),
        } = self.state
            && now >= d
        {
            if self.walk {
                // The walk of an un-configure round ends here: the next round's un-configure
                // reaches the module at position k (its input is asserted now).
                self.walk_end = k;
                return self.stale_round();
            }
            // Probe node k: it may have taken the node-ID with its confirmation lost.
            self.state = State::Probe { k, attempt };
            if !self.open_slot(now, k, false) {
                return;
            }
        }
        for i in 0..self.slots.len() {
            if let Some(s) = self.slots.get_mut(i) {
                s.client.handle_timeout(now);
            }
            self.client_events(now, i);
            if !self.is_busy() {
                return;
            }
        }
        self.after(now);
    }

    /// Next frame to send: NMT/LSS first, then the SDO clients in turn.
    #[must_use]
    pub fn poll_transmit(&mut self, now: Instant) -> Option<CanFrame> {
        if let Some(f) = self.out.pop_front() {
            if self.window_queued && self.out.is_empty() {
                self.window_queued = false;
                match self.state {
                    State::Configure {
                        k,
                        attempt,
                        deadline: None,
                    } => {
                        self.configure_cap = Some(now + self.cfg.lss_timeout);
                        self.state = State::Configure {
                            k,
                            attempt,
                            deadline: Some(now + self.cfg.lss_quiet.min(self.cfg.lss_timeout)),
                        };
                    }
                    State::OrderedConfigure {
                        node,
                        deadline: None,
                    } => {
                        self.state = State::OrderedConfigure {
                            node,
                            deadline: Some(now + self.cfg.lss_timeout),
                        };
                    }
                    State::StaleCheck {
                        deadline: None,
                        collecting,
                    } => {
                        self.state = State::StaleCheck {
                            deadline: Some(now + self.cfg.boot_window),
                            collecting,
                        };
                    }
                    _ => {}
                }
            }
            return Some(f);
        }
        if let State::Scan { started, attempt } = self.state {
            if !started {
                // The probe window counts from now: the frames before it are out.
                self.fastscan.start(now);
                self.state = State::Scan {
                    started: true,
                    attempt,
                };
            }
            return self.fastscan.poll_transmit();
        }
        let n = self.slots.len();
        for j in 0..n {
            let i = (self.rr + j) % n;
            if let Some(f) = self.slots.get_mut(i).and_then(|s| {
                let len = match s.step {
                    Step::Producer => 2,
                    Step::Consumer => 4,
                    _ => 0,
                };
                s.client.poll_transmit(&s.tx[..len])
            }) {
                self.rr = (i + 1) % n;
                return Some(f);
            }
        }
        None
    }

    /// When [`Master::handle_timeout`] should be called next.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        if !self.is_busy() {
            return None;
        }
        let mut t = self.deadline;
        let mut take = |x: Option<Instant>| {
            if let Some(x) = x {
                t = Some(t.map_or(x, |t: Instant| t.min(x)));
            }
        };
        match self.state {
            State::Configure { deadline, .. }
            | State::StaleCheck { deadline, .. }
            | State::OrderedConfigure { deadline, .. } => take(deadline),
            State::Scan { started: true, .. } => take(self.fastscan.poll_timeout()),
            _ => {}
        }
        for s in &self.slots {
            take(s.client.poll_timeout());
        }
        t
    }

    /// Next event.
    #[must_use]
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }
}

/// The lowest node-ID of a set (bit n − 1), 0 if empty.
fn lowest(set: u128) -> u8 {
    if set == 0 {
        0
    } else {
        u8::try_from(set.trailing_zeros() + 1).unwrap_or(0)
    }
}

/// The number of node-IDs in a set.
fn count(set: u128) -> u8 {
    u8::try_from(set.count_ones()).unwrap_or(u8::MAX)
}

/// Node-ID 1, where a set of node-IDs is unexpectedly empty.
const NODE_1: NodeId = match NodeId::new(1) {
    Some(n) => n,
    None => panic!("1 is a node-ID"),
};

#[cfg(test)]
mod tests {
    use super::*;

    fn drain_tx(m: &mut Master<4>, now: Instant) -> heapless::Vec<CanFrame, 16> {
        let mut v = heapless::Vec::new();
        while let Some(f) = m.poll_transmit(now) {
            let _ = v.push(f);
        }
        v
    }

    #[test]
    fn commission_starts_with_reset_unconfigure_and_configure_1() {
        let mut m = Master::<4>::new();
        let now = Instant::from_millis(1);
        m.commission(now, Config::default());
        let tx = drain_tx(&mut m, now);
        let payloads: heapless::Vec<(u16, &[u8]), 16> = tx
            .iter()
            .map(|f| (f.cob_id().unwrap_or(0xFFFF), f.payload()))
            .collect();
        assert_eq!(
            &payloads[..],
            &[
                (0x000, &[0x82, 0][..]),
                (0x7E5, &[0x04, 1, 0, 0, 0, 0, 0, 0][..]),
                (0x7E5, &[0x11, 0xFF, 0, 0, 0, 0, 0, 0][..]),
                (0x7E5, &[0x04, 0, 0, 0, 0, 0, 0, 0][..]),
                (0x7E5, &[0x11, 1, 0, 0, 0, 0, 0, 0][..]),
            ]
        );
        // The confirmation window starts when configure node-ID 1 is handed out.
        assert_eq!(m.poll_timeout(), Some(now + Config::default().lss_timeout));
        // A standard confirmation (the un-configure's) is not the one of node-ID 1 ...
        m.handle_frame(
            now,
            &CanFrame::new_standard(0x7E4, &[0x11, 0, 0, 0, 0, 0, 0, 0]).unwrap(),
        );
        assert_eq!(m.poll_event(), None);
        // ... the chain-rule confirmation echoing 1 is: arming frame, configure 2, serial read.
        m.handle_frame(
            now,
            &CanFrame::new_standard(0x7E4, &crate::lss::chain_confirmation(1)).unwrap(),
        );
        assert_eq!(
            m.poll_event(),
            Some(Event::Assigned {
                node: NodeId::new(1).unwrap()
            })
        );
        let tx = drain_tx(&mut m, now);
        let ids: heapless::Vec<(u16, usize), 16> = tx
            .iter()
            .map(|f| (f.cob_id().unwrap_or(0xFFFF), f.payload().len()))
            .collect();
        assert_eq!(&ids[..], &[(0x7E5, 0), (0x7E5, 8), (0x601, 8)]);
        assert_eq!(&tx[1].payload()[..2], &[0x11, 2]);
        assert_eq!(&tx[2].payload()[..4], &[0x40, 0x18, 0x10, 0x04]);
    }

    #[test]
    fn the_confirmation_window_follows_bus_traffic_up_to_the_timeout() {
        let cfg = Config {
            lss_quiet: Duration::from_millis(1),
            lss_timeout: Duration::from_millis(5),
            ..Config::default()
        };
        let mut m = Master::<4>::new();
        let t0 = Instant::from_millis(1);
        m.commission(t0, cfg);
        let _ = drain_tx(&mut m, t0);
        // 1 ms after configure node-ID 1 was handed out …
        assert_eq!(m.poll_timeout(), Some(t0 + Duration::from_millis(1)));
        // … moved on by every frame received (the bus is busy) …
        let other = CanFrame::new_standard(0x123, &[1, 2]).unwrap();
        for ms in 1..=6 {
            let t = t0 + Duration::from_micros(ms * 800);
            m.handle_frame(t, &other);
            let want = (t + Duration::from_millis(1)).min(t0 + Duration::from_millis(5));
            assert_eq!(m.poll_timeout(), Some(want), "after {ms} frames");
        }
    }

    #[test]
    fn abort_ends_with_one_failed_event() {
        let mut m = Master::<4>::new();
        m.commission(Instant::ZERO, Config::default());
        assert!(m.is_busy());
        m.abort();
        assert_eq!(m.poll_event(), Some(Event::Failed(Error::Aborted)));
        assert_eq!(m.poll_event(), None);
        assert!(!m.is_busy());
        assert_eq!(m.poll_timeout(), None);
        m.abort();
        assert_eq!(m.poll_event(), None);
    }

    /// A confirmation and a boot-up that came after the confirmation window (a loaded host, a
    /// slow bus bridge): the probe of node 1 went out before module 1 booted and was dropped
    /// by it. The late confirmation is the assignment, and the boot-up re-sends the serial read
    /// at once instead of waiting out the SDO timeout.
    #[test]
    fn a_late_confirmation_and_boot_up_during_the_probe_are_taken() {
        let cfg = Config {
            lss_quiet: Duration::from_millis(10),
            lss_timeout: Duration::from_millis(50),
            ..Config::default()
        };
        let serial_read = [0x40, 0x18, 0x10, 0x04, 0, 0, 0, 0];
        let mut m = Master::<4>::new();
        let t0 = Instant::from_millis(1);
        m.commission(t0, cfg);
        let _ = drain_tx(&mut m, t0);
        // Nothing for 10 ms: the probe of node 1 (its serial read).
        let t1 = t0 + Duration::from_millis(10);
        m.handle_timeout(t1);
        let tx = drain_tx(&mut m, t1);
        assert_eq!(tx.len(), 1);
        assert_eq!(
            (tx[0].cob_id(), tx[0].payload()),
            (Some(0x601), &serial_read[..])
        );
        // Then, late, module 1's boot-up (its SDO server starts now) and its confirmation.
        let t2 = t1 + Duration::from_micros(300);
        m.handle_frame(t2, &CanFrame::new_standard(0x701, &[0]).unwrap());
        let tx = drain_tx(&mut m, t2);
        assert_eq!(
            tx.len(),
            1,
            "the serial read is sent again after the boot-up"
        );
        assert_eq!(
            (tx[0].cob_id(), tx[0].payload()),
            (Some(0x601), &serial_read[..])
        );
        let t3 = t2 + Duration::from_micros(200);
        m.handle_frame(
            t3,
            &CanFrame::new_standard(0x7E4, &crate::lss::chain_confirmation(1)).unwrap(),
        );
        assert_eq!(
            m.poll_event(),
            Some(Event::Assigned {
                node: NodeId::new(1).unwrap()
            })
        );
        // Addressing goes on with node-ID 2 (arming frame, configure node-ID 2).
        let tx = drain_tx(&mut m, t3);
        let ids: heapless::Vec<(u16, usize), 16> = tx
            .iter()
            .map(|f| (f.cob_id().unwrap_or(0xFFFF), f.payload().len()))
            .collect();
        assert_eq!(&ids[..], &[(0x7E5, 0), (0x7E5, 8)]);
        assert_eq!(&tx[1].payload()[..2], &[0x11, 2]);
        // Node 1's serial answer starts its record upload; no second boot-up, no failure.
        m.handle_frame(
            t3,
            &CanFrame::new_standard(0x581, &[0x43, 0x18, 0x10, 0x04, 0xE9, 3, 0, 0]).unwrap(),
        );
        let tx = drain_tx(&mut m, t3);
        assert_eq!(tx.len(), 1);
        assert_eq!(tx[0].cob_id(), Some(0x601));
        assert_eq!(tx[0].payload()[0] & 0xE0, 0xA0, "block upload initiate");
        assert_eq!(m.serial(NodeId::new(1).unwrap()), Some(1001));
        assert_eq!(m.poll_event(), None);
    }
}
