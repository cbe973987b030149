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
//! 4. **End of the chain**: a *configure node-ID* nobody confirms within [`Config::lss_timeout`].
//!    Because a lost confirmation looks the same — and re-sending *configure node-ID* k would
//!    then give k to module k+1, already enabled by module k — the master first asks node k
//!    for its serial: an answer means module k took the node-ID (addressing continues); only
//!    when that SDO transfer fails for good is *configure node-ID* k sent again (up to
//!    [`Config::lss_retries`] times) and after that the chain ends with k − 1 modules.
//! 5. [`Event::Commissioned`] once every record is in; [`Event::Failed`] with a typed [`Error`]
//!    at the first problem (nothing half-applied: the records are only a result after
//!    `Commissioned`).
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
use crate::lss::{UNCONFIGURED, chain_confirmation};
use crate::nmt::{NmtCommand, NmtRequest};
use crate::record::{self, DecodeError, MAX_ENCODED_LEN, ValidationError};
use crate::sdo::AbortCode;
use crate::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;
use crate::wire::lss::LssRequest;
use crate::wire::sdo::{Initiate, SdoResponse};

/// The objects the master reads, from the device profile (0x1018:4 serial, 0x2000 record).
pub use crate::profile::{IDENTITY, IDENTITY_SERIAL, RECORD};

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
    /// *Configure node-ID* repeats for one position after the probe of node k failed.
    pub lss_retries: u8,
    /// SDO client settings of every node (timeout per frame, retries, block size).
    pub sdo: ClientConfig,
    /// Record uploads running at once (≥ 1).
    pub concurrent_uploads: u8,
    /// Total bound of the whole commissioning, from [`Master::commission`].
    pub total_timeout: Duration,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            lss_timeout: Duration::from_millis(20),
            lss_retries: 1,
            sdo: ClientConfig {
                timeout: Duration::from_millis(20),
                ..ClientConfig::default()
            },
            concurrent_uploads: 127,
            total_timeout: Duration::from_secs(10),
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
    /// Commissioning ended with an error.
    Failed(Error),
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
    /// A *configure node-ID* is queued: its deadline starts when it is handed out.
    configure_queued: bool,
    events: heapless::Deque<Event, EVENT_QUEUE>,
    rr: usize,
    deadline: Option<Instant>,
}

impl<const N: usize> Default for Master<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Master<N> {
    /// An idle master.
    pub fn new() -> Self {
        Master {
            cfg: Config::default(),
            state: State::Idle,
            slots: heapless::Vec::new(),
            out: heapless::Deque::new(),
            configure_queued: false,
            events: heapless::Deque::new(),
            rr: 0,
            deadline: None,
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
        self.deadline = Some(now + cfg.total_timeout);
        if let Some(f) = (NmtRequest {
            command: NmtCommand::ResetCommunication,
            target: 0,
        })
        .to_frame()
        {
            self.push(f);
        }
        self.lss(LssRequest::SwitchGlobal {
            configuration: true,
        });
        self.lss(LssRequest::ConfigureNodeId {
            node_id: UNCONFIGURED,
        });
        self.lss(LssRequest::SwitchGlobal {
            configuration: false,
        });
        self.configure(1, 0);
    }

    /// Stop: SDO transfers are aborted (their abort frames still come out of
    /// [`Master::poll_transmit`]), [`Event::Failed`] with [`Error::Aborted`].
    pub fn abort(&mut self) {
        if matches!(self.state, State::Idle | State::Done | State::Failed) {
            return;
        }
        self.fail(Error::Aborted);
    }

    /// Is commissioning running?
    pub fn is_busy(&self) -> bool {
        !matches!(self.state, State::Idle | State::Done | State::Failed)
    }

    /// Node `node`'s encoded record, once uploaded and valid.
    pub fn record(&self, node: NodeId) -> Option<&[u8]> {
        let s = self.slots.get(usize::from(node.get()) - 1)?;
        (s.step == Step::Done).then(|| &s.buf[..s.len])
    }

    /// Node `node`'s serial number (0x1018:4), once read.
    pub fn serial(&self, node: NodeId) -> Option<u32> {
        self.slots.get(usize::from(node.get()) - 1)?.serial
    }

    fn push(&mut self, f: CanFrame) {
        // The queue holds at most the reset's 4 frames + one configure node-ID.
        let _ = self.out.push_back(f);
    }

    fn lss(&mut self, r: LssRequest) {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        if let Some(f) = CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &b) {
            self.push(f);
        }
    }

    fn event(&mut self, e: Event) {
        let _ = self.events.push_back(e);
    }

    fn configure(&mut self, k: u8, attempt: u8) {
        self.lss(LssRequest::ConfigureNodeId { node_id: k });
        self.configure_queued = true;
        self.state = State::Configure {
            k,
            attempt,
            deadline: None,
        };
    }

    fn fail(&mut self, e: Error) {
        for s in self.slots.iter_mut() {
            if s.client.is_busy() {
                s.client.cancel(AbortCode::General);
            }
        }
        self.state = State::Failed;
        self.deadline = None;
        self.configure_queued = false;
        self.event(Event::Failed(e));
    }

    /// Creates the slot of node `k` (= slots.len() + 1) and starts its serial read.
    fn open_slot(&mut self, now: Instant, k: u8, assigned: bool) -> bool {
        let Some(node) = NodeId::new(k) else {
            return false;
        };
        if usize::from(k) != self.slots.len() + 1 {
            return usize::from(k) <= self.slots.len();
        }
        let mut client = SdoClient::new(node, self.cfg.sdo);
        // A fresh client is idle: starting cannot fail.
        let _ = client.upload(now, IDENTITY, IDENTITY_SERIAL, Mode::Segmented);
        let slot = Slot {
            client,
            step: Step::Serial,
            assigned,
            serial: None,
            len: 0,
            buf: [0; MAX_ENCODED_LEN],
        };
        if self.slots.push(slot).is_err() {
            self.fail(Error::TooManyModules { capacity: N });
            return false;
        }
        true
    }

    fn assigned(&mut self, now: Instant, k: u8) {
        let Some(node) = NodeId::new(k) else { return };
        if !self.open_slot(now, k, true) {
            return;
        }
        if let Some(s) = self.slots.get_mut(usize::from(k) - 1) {
            s.assigned = true;
        }
        self.next_position(node);
    }

    /// Position `node` has its node-ID: report it, then address the next position (or, after
    /// node-ID 127, finish).
    fn next_position(&mut self, node: NodeId) {
        self.event(Event::Assigned { node });
        let k = node.get();
        if k >= 127 {
            self.state = State::Finishing { count: k };
        } else {
            self.arm();
            self.configure(k + 1, 0);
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

    /// Process a frame from the bus.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        if !self.is_busy() {
            return;
        }
        let Some(id) = frame.cob_id() else { return };
        if id == cob::LSS_SLAVE_TO_MASTER {
            if let State::Configure { k, .. } = self.state
                && frame.payload() == chain_confirmation(k)
            {
                self.configure_queued = false;
                self.assigned(now, k);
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
        self.client_events(i);
    }

    fn client_events(&mut self, i: usize) {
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
                let was_assigned = core::mem::replace(&mut s.assigned, true);
                if !was_assigned
                    && let State::Probe { k, .. } = self.state
                    && k == node.get()
                {
                    // The probe answered: the module took the node-ID, its confirmation was lost.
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
            ClientEvent::Failed { index, sub, error } => {
                if let State::Probe { k, attempt } = self.state
                    && k == node.get()
                    && s.step == Step::Serial
                    && !s.assigned
                {
                    // Nobody has node-ID k: configure it again, or the chain ends.
                    self.slots.truncate(usize::from(k) - 1);
                    if attempt < self.cfg.lss_retries {
                        self.configure(k, attempt + 1);
                    } else {
                        self.chain_ended(k - 1);
                    }
                    return;
                }
                self.fail(Error::Sdo {
                    node,
                    index,
                    sub,
                    error,
                });
            }
            // Retrying, fallback to segmented, or a stale event: nothing to do.
            _ => {}
        }
    }

    /// Starts queued record uploads within the concurrency limit; finishes when all are in.
    fn after(&mut self, now: Instant) {
        if !self.is_busy() {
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
        if let State::Configure {
            k,
            attempt,
            deadline: Some(d),
        } = self.state
            && now >= d
        {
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
            self.client_events(i);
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
            if self.configure_queued
                && self.out.is_empty()
                && let State::Configure {
                    k,
                    attempt,
                    deadline: None,
                } = self.state
            {
                self.configure_queued = false;
                self.state = State::Configure {
                    k,
                    attempt,
                    deadline: Some(now + self.cfg.lss_timeout),
                };
            }
            return Some(f);
        }
        let n = self.slots.len();
        for j in 0..n {
            let i = (self.rr + j) % n;
            if let Some(f) = self
                .slots
                .get_mut(i)
                .and_then(|s| s.client.poll_transmit(&[]))
            {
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
        if let State::Configure { deadline, .. } = self.state {
            take(deadline);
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
}
