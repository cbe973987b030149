//! A classic CAN bus (ISO 11898-1, CAN 2.0A/B) in virtual time.
//!
//! Sans-IO: the bus never reads a clock. The owner (usually [`crate::world::World`]) asks for
//! [`SimBus::next_event`] and calls [`SimBus::process`] at that time; [`SimBus::run_until`] does
//! both for a bus used on its own.
//!
//! * Nodes [`attach`](SimBus::attach) and get a [`NodeHandle`]. Each node has 3 TX mailboxes and an
//!   RX FIFO (default depth 16, like bxCAN/FDCAN); a frame arriving at a full FIFO is dropped and
//!   sets the node's overrun flag.
//! * Arbitration: when the bus is idle and frames are pending, the pending frame with the lowest
//!   identifier (`embedded_can::Id`'s `Ord`: standard before extended of the same base) wins; ties by
//!   node order, then by mailbox request order.
//! * A frame occupies the bus for its exact stuffed bit length ([`frame_bits`]) including the
//!   3-bit intermission, then is delivered to every other connected node (no self-echo).
//! * Errors ([`crate::fault`]): a corrupted transmission is cut by an error frame and retried; a
//!   transmission nobody acknowledges (no other node connected) is retried too. Transmit/receive
//!   error counters follow the fault-confinement rules (TEC +8 per error, −1 per success; REC +1 /
//!   −1); TEC > 255 makes the node bus-off until [`SimBus::recover`]. A *duplicated* transmission
//!   ([`crate::fault::NodeFaults::tx_duplicate_probability`]) is delivered to every receiver and
//!   then sent again from the same mailbox (TEC +8; the error frame's own bus time is not modelled). The error-passive state is
//!   not modelled beyond the rule that an unacknowledged error-passive transmitter's TEC stops
//!   growing at 128.
//!
//! Bus time is kept in nanoseconds internally (bit times need not be whole microseconds); events
//! are reported as [`Instant`]s rounded up to the next microsecond.

use std::collections::VecDeque;

use embedded_can::{Frame, Id};
use protocol::time::Instant;
use protocol::wire::CanFrame;

use crate::fault::FaultInjector;
use crate::rng::SimRng;

/// Number of transmit mailboxes per node (bxCAN and FDCAN both have 3).
pub const TX_MAILBOXES: usize = 3;

/// Error flag (6, the superposition of flags assumed to be 6) + error delimiter (8) + intermission (3).
const ERROR_FRAME_BITS: u32 = 6 + 8 + 3;

/// Bus-wide settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BusConfig {
    /// Nominal bit rate, bit/s. Default 1 000 000.
    pub bit_rate: u32,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            bit_rate: 1_000_000,
        }
    }
}

/// Per-node settings.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeConfig {
    /// Frames the RX FIFO holds before overrun. Default 16.
    pub rx_fifo_depth: usize,
    /// A label for traces and reports (e.g. the module's serial).
    pub name: String,
}

impl Default for NodeConfig {
    fn default() -> Self {
        NodeConfig {
            rx_fifo_depth: 16,
            name: String::new(),
        }
    }
}

impl NodeConfig {
    /// Default FIFO depth, named node.
    pub fn named(name: impl Into<String>) -> Self {
        NodeConfig {
            name: name.into(),
            ..NodeConfig::default()
        }
    }
}

/// One attached node, by attachment order (which is also the arbitration tie-break order).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeHandle(usize);

impl NodeHandle {
    /// Attachment index, 0-based.
    pub fn index(self) -> usize {
        self.0
    }
}

/// Why a frame could not be queued for transmission.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TxError {
    /// All [`TX_MAILBOXES`] mailboxes hold pending frames.
    #[error("all {TX_MAILBOXES} transmit mailboxes are full")]
    MailboxesFull,
    /// The node is bus-off (transmit error counter exceeded 255).
    #[error("node is bus-off")]
    BusOff,
    /// The node is disconnected from the bus.
    #[error("node is disconnected from the bus")]
    Disconnected,
}

/// Why a frame could not be received.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum RxError {
    /// Frames were lost because the RX FIFO was full; reported once, then the flag is cleared.
    #[error("RX FIFO overrun: frames were lost")]
    Overrun,
}

/// A node's link state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkState {
    /// Sends and receives.
    Active,
    /// Transmit error counter exceeded 255: neither sends nor receives until [`SimBus::recover`].
    BusOff,
    /// Unplugged: neither sends nor receives, frames stay in its mailboxes.
    Disconnected,
}

/// Counters of one node.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Frames this node transmitted successfully.
    pub tx_frames: u64,
    /// Transmissions of this node destroyed by an error frame or not acknowledged.
    pub tx_errors: u64,
    /// Frames put into this node's RX FIFO.
    pub rx_frames: u64,
    /// Frames lost because the RX FIFO was full.
    pub rx_overruns: u64,
    /// Frames lost by an injected reception fault.
    pub rx_fault_drops: u64,
}

/// Bus-wide counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Frames transmitted successfully.
    pub frames: u64,
    /// Error frames (corrupted or unacknowledged transmissions).
    pub error_frames: u64,
    /// Bit times the bus was occupied (frames, error frames, intermissions).
    pub busy_bits: u64,
    /// Time the bus was occupied, ns.
    pub busy_ns: u64,
}

impl BusStats {
    /// Bus load over `elapsed` (busy time / elapsed), 0 when `elapsed` is zero.
    pub fn load(&self, elapsed: core::time::Duration) -> f64 {
        let e = elapsed.as_nanos();
        if e == 0 {
            0.0
        } else {
            self.busy_ns as f64 / e as f64
        }
    }
}

/// One successfully transmitted frame, as seen on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TracedFrame {
    /// End of the frame (end of EOF, when receivers accept it), µs rounded up.
    pub time: Instant,
    /// Transmitting node.
    pub from: NodeHandle,
    /// The frame.
    pub frame: CanFrame,
}

/// The stuffed length of a classic CAN frame, in bits: the one implementation in `protocol`.
pub use protocol::wire::bit_time::FrameBits;

/// Exact bit length of `frame` on the wire (ISO 11898-1 classic frame, data or remote): SOF,
/// identifier, control, data and CRC-15 with a stuff bit after every 5 equal bits, then the 13
/// never-stuffed tail bits ([`protocol::wire::bit_time`]).
pub fn frame_bits(frame: &CanFrame) -> FrameBits {
    protocol::wire::bit_time::frame_bit_counts(frame)
}

#[derive(Clone, Copy, Debug)]
struct Mailbox {
    frame: CanFrame,
    /// Request order, for the tie-break between equal identifiers of one node.
    seq: u64,
}

#[derive(Debug)]
struct Node {
    cfg: NodeConfig,
    tx: [Option<Mailbox>; TX_MAILBOXES],
    rx: VecDeque<CanFrame>,
    overrun: bool,
    link: LinkState,
    tec: u16,
    rec: u16,
    stats: NodeStats,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Outcome {
    Ok,
    Corrupted,
    NoAck,
}

#[derive(Clone, Copy, Debug)]
enum Line {
    Idle,
    Busy {
        node: usize,
        slot: usize,
        end_ns: u64,
        outcome: Outcome,
    },
}

/// The simulated bus. See the module documentation.
#[derive(Debug)]
pub struct SimBus {
    cfg: BusConfig,
    bit_ns: f64,
    nodes: Vec<Node>,
    line: Line,
    /// End of the last bus occupation, ns.
    free_ns: u64,
    seq: u64,
    faults: FaultInjector,
    stats: BusStats,
    trace: Option<Vec<TracedFrame>>,
    /// Nodes whose RX FIFO received a frame or whose mailbox freed since the last drain.
    notify: Vec<NodeHandle>,
}

impl SimBus {
    /// An empty bus; fault decisions are drawn from a stream seeded by `seed`.
    ///
    /// # Panics
    /// If `cfg.bit_rate` is zero (a configuration error of the simulation, not bus data).
    pub fn new(cfg: BusConfig, seed: u64) -> Self {
        assert!(cfg.bit_rate > 0, "bit rate must be positive");
        let mut root = SimRng::new(seed);
        SimBus {
            cfg,
            bit_ns: 1e9 / f64::from(cfg.bit_rate),
            nodes: Vec::new(),
            line: Line::Idle,
            free_ns: 0,
            seq: 0,
            faults: FaultInjector::new(root.fork(0xFA17)),
            stats: BusStats::default(),
            trace: None,
            notify: Vec::new(),
        }
    }

    /// The bus configuration.
    pub fn config(&self) -> BusConfig {
        self.cfg
    }

    /// Attaches a node (active, error counters zero). Preallocates its RX FIFO.
    pub fn attach(&mut self, cfg: NodeConfig) -> NodeHandle {
        let depth = cfg.rx_fifo_depth;
        self.nodes.push(Node {
            cfg,
            tx: [None; TX_MAILBOXES],
            rx: VecDeque::with_capacity(depth),
            overrun: false,
            link: LinkState::Active,
            tec: 0,
            rec: 0,
            stats: NodeStats::default(),
        });
        NodeHandle(self.nodes.len() - 1)
    }

    /// Number of attached nodes.
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// The configuration a node was attached with.
    pub fn node_config(&self, node: NodeHandle) -> &NodeConfig {
        &self.nodes[node.0].cfg
    }

    /// Queues `frame` in a free mailbox of `node`.
    pub fn try_transmit(&mut self, node: NodeHandle, frame: &CanFrame) -> Result<(), TxError> {
        self.seq += 1;
        let seq = self.seq;
        let n = &mut self.nodes[node.0];
        match n.link {
            LinkState::BusOff => return Err(TxError::BusOff),
            LinkState::Disconnected => return Err(TxError::Disconnected),
            LinkState::Active => {}
        }
        let slot =
            n.tx.iter_mut()
                .find(|m| m.is_none())
                .ok_or(TxError::MailboxesFull)?;
        *slot = Some(Mailbox { frame: *frame, seq });
        Ok(())
    }

    /// Takes the oldest frame from `node`'s RX FIFO. After frames were lost to a full FIFO,
    /// returns [`RxError::Overrun`] once (before the remaining frames).
    pub fn receive(&mut self, node: NodeHandle) -> Result<Option<CanFrame>, RxError> {
        let n = &mut self.nodes[node.0];
        if n.overrun {
            n.overrun = false;
            return Err(RxError::Overrun);
        }
        Ok(n.rx.pop_front())
    }

    /// Frames waiting in `node`'s RX FIFO.
    pub fn rx_len(&self, node: NodeHandle) -> usize {
        self.nodes[node.0].rx.len()
    }

    /// Frames waiting in `node`'s transmit mailboxes (including one being transmitted).
    pub fn tx_pending(&self, node: NodeHandle) -> usize {
        self.nodes[node.0].tx.iter().filter(|m| m.is_some()).count()
    }

    /// Removes every pending frame of `node` (a controller reset). A frame being transmitted
    /// finishes on the wire but is not retried.
    pub fn abort_pending(&mut self, node: NodeHandle) {
        let busy_slot = match self.line {
            Line::Busy { node: b, slot, .. } if b == node.0 => Some(slot),
            _ => None,
        };
        for (i, m) in self.nodes[node.0].tx.iter_mut().enumerate() {
            if Some(i) != busy_slot {
                *m = None;
            }
        }
    }

    /// Link state of `node`.
    pub fn link_state(&self, node: NodeHandle) -> LinkState {
        self.nodes[node.0].link
    }

    /// Transmit and receive error counters of `node`.
    pub fn error_counters(&self, node: NodeHandle) -> (u16, u16) {
        let n = &self.nodes[node.0];
        (n.tec, n.rec)
    }

    /// Plugs (`true`) or unplugs (`false`) `node`. A bus-off node stays bus-off when plugged.
    pub fn set_connected(&mut self, node: NodeHandle, connected: bool) {
        let n = &mut self.nodes[node.0];
        n.link = match (connected, n.link) {
            (false, _) => LinkState::Disconnected,
            (true, LinkState::Disconnected) => LinkState::Active,
            (true, other) => other,
        };
    }

    /// Forces `node` bus-off (as if its TEC exceeded 255).
    pub fn force_bus_off(&mut self, node: NodeHandle) {
        let n = &mut self.nodes[node.0];
        n.link = LinkState::BusOff;
        n.tec = 256;
    }

    /// Bus-off recovery: error counters to zero, node active again (pending frames kept).
    pub fn recover(&mut self, node: NodeHandle) {
        let n = &mut self.nodes[node.0];
        if n.link == LinkState::BusOff {
            n.link = LinkState::Active;
        }
        n.tec = 0;
        n.rec = 0;
    }

    /// The fault injector (configure per-node faults here).
    pub fn faults_mut(&mut self) -> &mut FaultInjector {
        &mut self.faults
    }

    /// The fault injector, read-only.
    pub fn faults(&self) -> &FaultInjector {
        &self.faults
    }

    /// Bus counters.
    pub fn stats(&self) -> BusStats {
        self.stats
    }

    /// Counters of `node`.
    pub fn node_stats(&self, node: NodeHandle) -> NodeStats {
        self.nodes[node.0].stats
    }

    /// Starts recording every successful frame (see [`SimBus::take_trace`]).
    pub fn enable_trace(&mut self) {
        if self.trace.is_none() {
            self.trace = Some(Vec::new());
        }
    }

    /// Frames recorded since the last call (empty if tracing is off).
    pub fn take_trace(&mut self) -> Vec<TracedFrame> {
        self.trace.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// Nodes that received a frame or had a mailbox freed since the last call (each once, in
    /// node order). The world wakes their devices.
    pub fn drain_notifications(&mut self, out: &mut Vec<NodeHandle>) {
        self.notify.sort_unstable();
        self.notify.dedup();
        out.append(&mut self.notify);
    }

    /// Is a frame on the wire?
    pub fn is_busy(&self) -> bool {
        matches!(self.line, Line::Busy { .. })
    }

    /// Does any active node have a frame waiting?
    pub fn has_pending(&self) -> bool {
        self.nodes
            .iter()
            .any(|n| n.link == LinkState::Active && n.tx.iter().any(Option::is_some))
    }

    /// When the bus next needs [`SimBus::process`], given the owner's current time `now`:
    /// the end of the frame on the wire, `now` (or the end of the last occupation if later) when
    /// idle with frames pending, `None` when idle with nothing to send.
    pub fn next_event(&self, now: Instant) -> Option<Instant> {
        match self.line {
            Line::Busy { end_ns, .. } => Some(ns_to_instant(end_ns)),
            Line::Idle if self.has_pending() => Some(now.max(ns_to_instant(self.free_ns))),
            Line::Idle => None,
        }
    }

    /// Handles the bus event due at `now` — one step: either completes the frame on the wire
    /// (if it ends by `now`) or, on an idle bus, starts the arbitration winner. Completing and
    /// starting are separate steps so that nodes woken by a delivery can queue a reply that
    /// takes part in the next arbitration at the same instant.
    pub fn process(&mut self, now: Instant) {
        let now_ns = now.as_micros().saturating_mul(1000);
        match self.line {
            Line::Busy {
                node,
                slot,
                end_ns,
                outcome,
            } => {
                if end_ns <= now_ns {
                    self.complete(node, slot, end_ns, outcome);
                }
            }
            Line::Idle => self.start(now_ns),
        }
    }

    /// Runs the bus alone (no devices) until `t`: every frame that ends by `t` is delivered.
    pub fn run_until(&mut self, t: Instant) {
        let mut now = ns_to_instant(self.free_ns);
        while let Some(ev) = self.next_event(now) {
            if ev > t {
                break;
            }
            now = ev;
            self.process(now);
        }
    }

    fn start(&mut self, now_ns: u64) {
        // Arbitration: lowest identifier; ties by node order then request order.
        let mut best: Option<(Id, usize, u64, usize)> = None;
        for (ni, n) in self.nodes.iter().enumerate() {
            if n.link != LinkState::Active {
                continue;
            }
            for (si, m) in n.tx.iter().enumerate() {
                if let Some(m) = m {
                    let key = (m.frame.id(), ni, m.seq, si);
                    if best.is_none_or(|b| (key.0, key.1, key.2) < (b.0, b.1, b.2)) {
                        best = Some(key);
                    }
                }
            }
        }
        let Some((_, node, _, slot)) = best else {
            return;
        };
        let Some(mb) = self.nodes[node].tx[slot] else {
            return;
        };
        let bits = frame_bits(&mb.frame);
        let receivers = self
            .nodes
            .iter()
            .enumerate()
            .any(|(i, n)| i != node && n.link == LinkState::Active);
        let outcome = if !receivers {
            Outcome::NoAck
        } else if self.faults.corrupt_on_tx(NodeHandle(node), &mb.frame) {
            Outcome::Corrupted
        } else {
            Outcome::Ok
        };
        let nbits = match outcome {
            Outcome::Ok => bits.total,
            // Receivers flag the CRC error after the ACK delimiter.
            Outcome::Corrupted => bits.stuffed_through_crc + 3 + ERROR_FRAME_BITS,
            // The transmitter sees a recessive ACK slot and flags it on the next bit.
            Outcome::NoAck => bits.stuffed_through_crc + 2 + ERROR_FRAME_BITS,
        };
        let start_ns = now_ns.max(self.free_ns);
        let dur_ns = (f64::from(nbits) * self.bit_ns).round() as u64;
        self.stats.busy_bits += u64::from(nbits);
        self.stats.busy_ns += dur_ns;
        self.line = Line::Busy {
            node,
            slot,
            end_ns: start_ns + dur_ns,
            outcome,
        };
    }

    fn complete(&mut self, node: usize, slot: usize, end_ns: u64, outcome: Outcome) {
        self.line = Line::Idle;
        self.free_ns = end_ns;
        let Some(mb) = self.nodes[node].tx[slot] else {
            return;
        };
        match outcome {
            Outcome::Ok => {
                // A duplicate: receivers accept the frame, the transmitter keeps its mailbox
                // and sends the frame again (an error flagged in the last bit of EOF).
                let duplicate = self.faults.duplicate_on_tx(NodeHandle(node), &mb.frame);
                if duplicate {
                    self.tx_error(node, 8);
                } else {
                    let tx = &mut self.nodes[node];
                    tx.tx[slot] = None;
                    tx.tec = tx.tec.saturating_sub(1);
                    self.notify.push(NodeHandle(node));
                }
                self.nodes[node].stats.tx_frames += 1;
                self.stats.frames += 1;
                for i in 0..self.nodes.len() {
                    if i == node || self.nodes[i].link != LinkState::Active {
                        continue;
                    }
                    if self.faults.drop_on_rx(NodeHandle(i), &mb.frame) {
                        self.nodes[i].stats.rx_fault_drops += 1;
                        continue;
                    }
                    let r = &mut self.nodes[i];
                    r.rec = r.rec.saturating_sub(1);
                    if r.rx.len() >= r.cfg.rx_fifo_depth {
                        r.overrun = true;
                        r.stats.rx_overruns += 1;
                    } else {
                        r.rx.push_back(mb.frame);
                        r.stats.rx_frames += 1;
                        self.notify.push(NodeHandle(i));
                    }
                }
                if let Some(t) = self.trace.as_mut() {
                    t.push(TracedFrame {
                        time: ns_to_instant(end_ns),
                        from: NodeHandle(node),
                        frame: mb.frame,
                    });
                }
            }
            Outcome::Corrupted => {
                self.stats.error_frames += 1;
                for (i, r) in self.nodes.iter_mut().enumerate() {
                    if i != node && r.link == LinkState::Active {
                        r.rec = r.rec.saturating_add(1);
                    }
                }
                self.tx_error(node, 8);
            }
            Outcome::NoAck => {
                self.stats.error_frames += 1;
                // Fault-confinement exception: an error-passive transmitter that sees no ACK
                // does not increase its TEC.
                let inc = if self.nodes[node].tec >= 128 { 0 } else { 8 };
                self.tx_error(node, inc);
            }
        }
    }

    fn tx_error(&mut self, node: usize, inc: u16) {
        let n = &mut self.nodes[node];
        n.stats.tx_errors += 1;
        n.tec = n.tec.saturating_add(inc);
        if n.tec > 255 {
            n.link = LinkState::BusOff;
        }
    }
}

/// Nanoseconds to an [`Instant`], rounded up to the next microsecond.
fn ns_to_instant(ns: u64) -> Instant {
    Instant::from_micros(ns.div_ceil(1000))
}
