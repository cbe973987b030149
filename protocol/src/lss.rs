//! LSS (layer setting services, CiA 305): assign node-IDs and bit timing by LSS address
//! (0x1018 vendor/product/revision/serial), plus modrob's **chain-order addressing**.
//!
//! # Chain-order addressing (modrob design decision)
//!
//! CAN gives identities, not positions, but the arm model needs the modules in physical order. Every
//! module therefore has a daisy-chain *enable input* (from its proximal neighbour, or tied active at the
//! base) and an *enable output* (to its distal neighbour), as digital pins:
//!
//! 1. A slave takes part in LSS **only while its input is asserted** ([`LssSlave::set_chain_input`]);
//!    otherwise it ignores every LSS frame.
//! 2. A slave **asserts its output once it has a node-ID** and its input is asserted
//!    ([`LssSlave::chain_output`]).
//! 3. At power-up all modules are unconfigured (node-ID 0xFF); only the first module sees an asserted
//!    input. The master ([`ChainMaster`]) repeats, for k = 1, 2, …:
//!    *identify non-configured* (0x4C) — no answer within the timeout ends the scan; *Fastscan* finds
//!    the one enabled unconfigured slave's address and puts it into configuration state;
//!    *configure node-ID* k (0x11); *switch global waiting* (0x04 0) — the slave activates k, sends its
//!    NMT boot-up and asserts its output, which enables the next module; the master waits one timeout
//!    for the enable line to settle before the next round.
//! 4. So node-ID k is the k-th module from the base, and the master learns each one's LSS address in
//!    order ([`ChainEvent::Assigned`]).
//!
//! # Addressing by chain position alone (modrob rule, no identity scan)
//!
//! The scan above must single out the new module by its LSS address because a *configured*
//! module whose input is asserted still obeys *switch state global* and *configure node-ID*. The
//! chain rule removes that need:
//!
//! 5. **An enabled unconfigured slave in waiting state takes a node-ID at once.** A slave whose
//!    chain input is asserted and was already asserted when it handled an earlier LSS frame
//!    (*armed*, see below), which has no node-ID (active and pending 0xFF) and is in LSS
//!    waiting state, answers *configure node-ID* k (k in 1..=127) like a slave in configuration
//!    state (confirmation 0x11, error 0 — with k echoed in byte 3, reserved in CiA 305, so that
//!    the master cannot take a repeated or stale confirmation for the one of k) and activates k
//!    immediately
//!    ([`LssEvent::NodeIdActivated`]: boot-up, chain output asserted) — as if *switch state
//!    global (waiting)* had followed. Configured slaves in waiting state ignore *configure
//!    node-ID* as CiA 305 says, so with healthy chain lines exactly one module takes it.
//! 6. **Unless another slave was selected.** A slave that sees a *switch state selective* (the
//!    serial-number part, 0x43) or a Fastscan confirmation of the serial (`BitChecked` 0,
//!    `LSSNext < LSSSub`) that did not select itself leaves rule 5 disarmed until the next
//!    *switch state global*: a foreign tool that selected one slave and configures it gets
//!    exactly CiA 305 behaviour, even while an unaddressed module is enabled.
//!
//! 7. **Armed only by a frame after the input rose.** Module k asserts its output while it
//!    handles *configure node-ID* k; module k+1 may handle that same frame a moment later with
//!    its input already asserted (on the simulated bus it does, at the same instant), and must
//!    not take k as well. So a slave is armed only by an LSS frame it handled while enabled
//!    *before* the *configure node-ID*; deasserting the input disarms it. Between the
//!    confirmation of k and *configure node-ID* k+1 the master sends one **arming frame**: COB-ID
//!    0x7E5 without data (47 bits; every CiA 305 service has 8 data bytes, so CiA 305 slaves
//!    ignore it). The base module is armed by the un-configure frames of the reset.
//!
//! So the master assigns node-ID k to "the one enabled unconfigured module" with *configure
//! node-ID* k + its confirmation (and the module's boot-up), plus the arming frame: 4 frames per
//! module. Nothing else
//! changes: *switch state global* / *selective*, Fastscan (still only answered in waiting state
//! by unconfigured slaves), inquire, identify, store behave as CiA 305 specifies, so the
//! [`ChainMaster`] above and foreign LSS masters keep working. The identity is then checked from
//! the uploaded record and 0x1018 (see `protocol::master`). A chain line stuck high enables two
//! unconfigured modules at once: both take the same node-ID and their identical LSS answers and
//! boot-ups merge on CAN, so that is detected at the first SDO answer in which they differ (the
//! serial, 0x1018:4) — see `protocol::master`.
//!
//! To re-learn the order (modules re-plugged), the master un-configures everybody: switch global
//! configuration, configure node-ID 0xFF, switch global waiting; every slave drops its output
//! ([`LssEvent::Unconfigured`]) and the scan starts again from the base.
//!
//! # Fastscan (CiA 305 §8.4.1)
//!
//! `[0x51, IDNumber u32, BitChecked, LSSSub, LSSNext]`. BitChecked 0x80 resets every unconfigured slave
//! (`LSSPos = 0`, all answer 0x4F). Otherwise a slave with `LSSPos == LSSSub` answers iff bits
//! 31..BitChecked of its address part equal those of IDNumber; with BitChecked 0 it moves to
//! `LSSPos = LSSNext`, or — when `LSSNext < LSSSub`, the confirmation of the serial number — it enters
//! configuration state.
//! [`FastscanMaster`] finds one address in ≤ 1 + 4·33 probes, each "1" bit costing one timeout.

use crate::cob;
use crate::cob::NodeId;
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;
use crate::wire::lss::{LssAddress, LssRequest, LssResponse};

/// The unconfigured node-ID value.
pub const UNCONFIGURED: u8 = 0xFF;

/// LSS slave mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LssMode {
    /// Normal operation; only switch/identify/fastscan services are answered.
    Waiting,
    /// Configuration state: node-ID, bit timing, store, inquire are served.
    Configuration,
}

/// What the firmware must do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LssEvent {
    /// An unconfigured slave got node-ID and was switched to waiting: start NMT with this node-ID
    /// (reset communication, boot-up).
    NodeIdActivated(NodeId),
    /// The pending node-ID was set to 0xFF and the slave switched to waiting: stop using the node-ID.
    Unconfigured,
    /// Bit timing (CiA 305 table 0 index: 0 = 1000k, 1 = 800k, 2 = 500k, 3 = 250k, 4 = 125k, 6 = 50k,
    /// 7 = 20k, 8 = 10k) was configured; apply on [`LssEvent::ActivateBitTiming`].
    BitTimingConfigured(u8),
    /// Switch to the configured bit timing after the delay (ms), and wait the delay again.
    ActivateBitTiming(u16),
    /// Store the pending node-ID and bit timing in non-volatile memory.
    Store {
        /// Pending node-ID (0xFF = unconfigured).
        node_id: u8,
    },
}

/// The LSS slave of one module.
#[derive(Clone, Debug)]
pub struct LssSlave {
    address: LssAddress,
    active: u8,
    pending: u8,
    mode: LssMode,
    selective_step: u8,
    identify_step: u8,
    identify_ok: bool,
    fastscan_pos: u8,
    chain_in: bool,
    /// Rule 6 of the module docs: another slave was selected since the last switch state global.
    other_selected: bool,
    /// Rule 7 of the module docs: an LSS frame was handled while the input was asserted.
    armed: bool,
    store_supported: bool,
    out: Option<CanFrame>,
    event: Option<LssEvent>,
}

impl LssSlave {
    /// A slave with `address` and the node-ID loaded from storage (`None` = unconfigured). The chain
    /// input starts deasserted. `store_supported`: whether 0x17 is answered with success.
    pub fn new(address: LssAddress, node_id: Option<NodeId>, store_supported: bool) -> Self {
        let id = node_id.map_or(UNCONFIGURED, NodeId::get);
        LssSlave {
            address,
            active: id,
            pending: id,
            mode: LssMode::Waiting,
            selective_step: 0,
            identify_step: 0,
            identify_ok: true,
            fastscan_pos: 0,
            chain_in: false,
            other_selected: false,
            armed: false,
            store_supported,
            out: None,
            event: None,
        }
    }

    /// The daisy-chain enable input (from the proximal module).
    pub fn set_chain_input(&mut self, asserted: bool) {
        self.chain_in = asserted;
        if !asserted {
            self.armed = false;
        }
    }

    /// The daisy-chain enable output: input asserted and a node-ID active.
    pub fn chain_output(&self) -> bool {
        self.chain_in && self.active != UNCONFIGURED
    }

    /// The active node-ID.
    pub fn node_id(&self) -> Option<NodeId> {
        NodeId::new(self.active)
    }

    /// Current mode.
    pub fn mode(&self) -> LssMode {
        self.mode
    }

    /// The LSS address.
    pub fn address(&self) -> LssAddress {
        self.address
    }

    /// NMT *reset communication* (CiA 305): the pending node-ID becomes the active one. Returns
    /// [`LssEvent::Unconfigured`] if that un-configures the node (pending 0xFF),
    /// [`LssEvent::NodeIdActivated`] if the active node-ID changed to another one, `None` if it
    /// stays as it was.
    pub fn apply_pending(&mut self) -> Option<LssEvent> {
        if self.pending == self.active {
            return None;
        }
        self.active = self.pending;
        Some(match NodeId::new(self.active) {
            Some(n) => LssEvent::NodeIdActivated(n),
            None => LssEvent::Unconfigured,
        })
    }

    /// Frame to send.
    #[must_use]
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.out.take()
    }

    /// Latest event.
    #[must_use]
    pub fn poll_event(&mut self) -> Option<LssEvent> {
        self.event.take()
    }

    fn reply(&mut self, r: LssResponse) {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        self.out = CanFrame::new_standard(cob::LSS_SLAVE_TO_MASTER, &b);
    }

    fn enter_waiting(&mut self) {
        if self.mode == LssMode::Configuration {
            if self.pending == UNCONFIGURED && self.active != UNCONFIGURED {
                self.active = UNCONFIGURED;
                self.event = Some(LssEvent::Unconfigured);
            } else if let Some(n) = NodeId::new(self.pending)
                && self.active == UNCONFIGURED
            {
                self.active = self.pending;
                self.event = Some(LssEvent::NodeIdActivated(n));
            }
        }
        self.mode = LssMode::Waiting;
    }

    /// Process a frame (only 0x7E5 matters, and only while the chain input is asserted).
    pub fn handle_frame(&mut self, frame: &CanFrame) {
        if frame.cob_id() != Some(cob::LSS_MASTER_TO_SLAVE) || !self.chain_in {
            return;
        }
        let unconfigured = self.active == UNCONFIGURED && self.pending == UNCONFIGURED;
        let armed = core::mem::replace(&mut self.armed, true);
        match LssRequest::parse(frame.payload()) {
            LssRequest::SwitchGlobal { configuration } => {
                if configuration {
                    self.mode = LssMode::Configuration;
                } else {
                    self.enter_waiting();
                }
                self.selective_step = 0;
                self.other_selected = false;
            }
            LssRequest::SwitchSelective { part, value } => {
                if self.mode != LssMode::Waiting {
                    return;
                }
                if part == self.selective_step && self.address.part(part) == Some(value) {
                    self.selective_step += 1;
                    if self.selective_step == 4 {
                        self.selective_step = 0;
                        self.mode = LssMode::Configuration;
                        self.reply(LssResponse::SwitchSelective);
                    }
                } else {
                    self.selective_step = 0;
                    if part == 3 {
                        self.other_selected = true;
                    }
                }
            }
            LssRequest::ConfigureNodeId { node_id } => {
                if self.mode != LssMode::Configuration {
                    // Rule 5 of the module docs (chain position alone).
                    if let Some(n) = NodeId::new(node_id)
                        && unconfigured
                        && armed
                        && !self.other_selected
                    {
                        self.pending = node_id;
                        self.active = node_id;
                        self.event = Some(LssEvent::NodeIdActivated(n));
                        self.out = CanFrame::new_standard(
                            cob::LSS_SLAVE_TO_MASTER,
                            &chain_confirmation(node_id),
                        );
                    }
                    return;
                }
                let ok = NodeId::new(node_id).is_some() || node_id == UNCONFIGURED;
                if ok {
                    self.pending = node_id;
                }
                self.reply(LssResponse::Confirm {
                    cs: 0x11,
                    error: u8::from(!ok),
                    spec: 0,
                });
            }
            LssRequest::ConfigureBitTiming { table, index } => {
                if self.mode != LssMode::Configuration {
                    return;
                }
                let ok = table == 0 && index <= 8 && index != 5;
                if ok {
                    self.event = Some(LssEvent::BitTimingConfigured(index));
                }
                self.reply(LssResponse::Confirm {
                    cs: 0x13,
                    error: u8::from(!ok),
                    spec: 0,
                });
            }
            LssRequest::ActivateBitTiming { delay_ms } => {
                if self.mode == LssMode::Configuration {
                    self.event = Some(LssEvent::ActivateBitTiming(delay_ms));
                }
            }
            LssRequest::StoreConfiguration => {
                if self.mode != LssMode::Configuration {
                    return;
                }
                if self.store_supported {
                    self.event = Some(LssEvent::Store {
                        node_id: self.pending,
                    });
                }
                self.reply(LssResponse::Confirm {
                    cs: 0x17,
                    error: u8::from(!self.store_supported),
                    spec: 0,
                });
            }
            LssRequest::IdentifyRemote { step, value } => {
                if step == 0 {
                    self.identify_ok = true;
                    self.identify_step = 0;
                }
                if step != self.identify_step {
                    self.identify_step = 0;
                    self.identify_ok = false;
                    return;
                }
                let a = self.address;
                let m = match step {
                    0 => a.vendor == value,
                    1 => a.product == value,
                    2 => a.revision >= value,
                    3 => a.revision <= value,
                    4 => a.serial >= value,
                    _ => a.serial <= value,
                };
                self.identify_ok &= m;
                self.identify_step += 1;
                if step == 5 {
                    self.identify_step = 0;
                    if self.identify_ok {
                        self.reply(LssResponse::IdentifySlave);
                    }
                }
            }
            LssRequest::IdentifyNonConfigured => {
                if unconfigured {
                    self.reply(LssResponse::IdentifyNonConfigured);
                }
            }
            LssRequest::Fastscan {
                id_number,
                bit_checked,
                sub,
                next,
            } => {
                // Rule 6: a confirmation of the serial that does not select this slave selects
                // another one (cleared below if it does select this one).
                let confirms_serial = bit_checked == 0 && next < sub;
                if confirms_serial {
                    self.other_selected = true;
                }
                if !unconfigured || self.mode != LssMode::Waiting {
                    return;
                }
                if bit_checked == 0x80 {
                    self.fastscan_pos = 0;
                    return self.reply(LssResponse::IdentifySlave);
                }
                if sub != self.fastscan_pos || next > 3 {
                    return;
                }
                let (Some(own), Some(mask)) = (
                    self.address.part(sub),
                    u32::MAX.checked_shl(u32::from(bit_checked)),
                ) else {
                    return;
                };
                if (own ^ id_number) & mask != 0 {
                    return;
                }
                self.reply(LssResponse::IdentifySlave);
                if bit_checked == 0 {
                    // `next < sub` marks the final confirmation (sub 3 → next 0): address complete.
                    if next < sub {
                        self.mode = LssMode::Configuration;
                        self.fastscan_pos = 0;
                        self.other_selected = false;
                    } else {
                        self.fastscan_pos = next;
                    }
                }
            }
            LssRequest::Inquire { part } => {
                if self.mode != LssMode::Configuration {
                    return;
                }
                let value = match self.address.part(part) {
                    Some(v) => v,
                    None => u32::from(self.active),
                };
                self.reply(LssResponse::Inquire { part, value });
            }
            LssRequest::Unknown(_) => {}
        }
    }
}

/// The confirmation of *configure node-ID* `node_id` under rule 5 of the module docs: the
/// CiA 305 confirmation (0x11, error 0, spec 0) with the node-ID echoed in byte 3.
pub const fn chain_confirmation(node_id: u8) -> [u8; 8] {
    [0x11, 0, 0, node_id, 0, 0, 0, 0]
}

/// Outcome of a Fastscan run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FastscanResult {
    /// No unconfigured slave answered the reset probe.
    NoSlave,
    /// Found this slave; it is now in LSS configuration state.
    Found(LssAddress),
    /// A slave stopped answering during confirmation (bus error or a slave went away).
    Lost,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum FsPhase {
    Idle,
    Reset,
    Bit { sub: u8, bit: u8 },
    Confirm { sub: u8 },
}

/// Fastscan master: finds one unconfigured slave's LSS address.
#[derive(Clone, Debug)]
pub struct FastscanMaster {
    timeout: Duration,
    phase: FsPhase,
    id: [u32; 4],
    answered: bool,
    deadline: Option<Instant>,
    out: Option<CanFrame>,
    result: Option<FastscanResult>,
}

impl FastscanMaster {
    /// `timeout`: how long to wait for an answer to each probe (python-canopen uses 0.5 s; on a quiet
    /// bus a few frame times are enough).
    pub fn new(timeout: Duration) -> Self {
        FastscanMaster {
            timeout,
            phase: FsPhase::Idle,
            id: [0; 4],
            answered: false,
            deadline: None,
            out: None,
            result: None,
        }
    }

    /// Start a scan (restarts a running one).
    pub fn start(&mut self, now: Instant) {
        self.id = [0; 4];
        self.phase = FsPhase::Reset;
        self.probe(now, 0, 0x80, 0, 0);
    }

    /// Is a scan running?
    pub fn is_busy(&self) -> bool {
        self.phase != FsPhase::Idle
    }

    fn probe(&mut self, now: Instant, id_number: u32, bit_checked: u8, sub: u8, next: u8) {
        let mut b = [0u8; 8];
        LssRequest::Fastscan {
            id_number,
            bit_checked,
            sub,
            next,
        }
        .emit(&mut b);
        self.out = CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &b);
        self.answered = false;
        self.deadline = Some(now + self.timeout);
    }

    fn finish(&mut self, r: FastscanResult) {
        self.phase = FsPhase::Idle;
        self.deadline = None;
        self.result = Some(r);
    }

    fn probe_bit(&mut self, now: Instant, sub: u8, bit: u8) {
        self.phase = FsPhase::Bit { sub, bit };
        // Candidate: bits above `bit` as found so far, bit `bit` = 0.
        let v = self.id[usize::from(sub)] & !(1u32 << bit);
        self.probe(now, v, bit, sub, sub);
    }

    /// Collect answers (0x4F on 0x7E4). Several slaves may answer at once; any answer counts.
    pub fn handle_frame(&mut self, _now: Instant, frame: &CanFrame) {
        if frame.cob_id() == Some(cob::LSS_SLAVE_TO_MASTER)
            && LssResponse::parse(frame.payload()) == LssResponse::IdentifySlave
            && self.phase != FsPhase::Idle
        {
            self.answered = true;
        }
    }

    /// The probe window ends at the deadline: evaluate and send the next probe.
    pub fn handle_timeout(&mut self, now: Instant) {
        if self.deadline.is_none_or(|d| now < d) {
            return;
        }
        let answered = self.answered;
        match self.phase {
            FsPhase::Idle => self.deadline = None,
            FsPhase::Reset => {
                if answered {
                    self.probe_bit(now, 0, 31);
                } else {
                    self.finish(FastscanResult::NoSlave);
                }
            }
            FsPhase::Bit { sub, bit } => {
                let s = usize::from(sub);
                if answered {
                    self.id[s] &= !(1u32 << bit);
                } else {
                    self.id[s] |= 1u32 << bit;
                }
                if bit > 0 {
                    self.probe_bit(now, sub, bit - 1);
                } else {
                    self.phase = FsPhase::Confirm { sub };
                    self.probe(now, self.id[s], 0, sub, (sub + 1) % 4);
                }
            }
            FsPhase::Confirm { sub } => {
                if !answered {
                    self.finish(FastscanResult::Lost);
                } else if sub == 3 {
                    self.finish(FastscanResult::Found(LssAddress::from_parts(self.id)));
                } else {
                    self.probe_bit(now, sub + 1, 31);
                }
            }
        }
    }

    /// End of the current probe window.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.deadline
    }

    /// Next probe.
    #[must_use]
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.out.take()
    }

    /// The result, once.
    #[must_use]
    pub fn poll_result(&mut self) -> Option<FastscanResult> {
        self.result.take()
    }
}

/// Events of the chain-order scan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ChainEvent {
    /// The module at chain position `node` (1 = next to the base) has this LSS address.
    Assigned {
        /// Node-ID = chain position.
        node: NodeId,
        /// Its LSS address.
        address: LssAddress,
    },
    /// The scan ended: `count` modules were assigned.
    Finished {
        /// Number of modules.
        count: u8,
    },
    /// The scan stopped: the module at position `position` did not complete (no confirmation,
    /// refused node-ID, or lost during Fastscan).
    Failed {
        /// Chain position that failed.
        position: u8,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ChainPhase {
    Idle,
    /// Waiting for the newly configured module's chain output to enable the next module.
    Settle,
    Identify,
    Fastscan,
    Configure(LssAddress),
}

/// Chain-order addressing master (see the module docs): assigns node-IDs first_id, first_id+1, … in
/// physical order.
#[derive(Clone, Debug)]
pub struct ChainMaster {
    timeout: Duration,
    next_id: u8,
    count: u8,
    phase: ChainPhase,
    answered: bool,
    deadline: Option<Instant>,
    fastscan: FastscanMaster,
    out: heapless::Deque<CanFrame, 2>,
    events: heapless::Deque<ChainEvent, 4>,
}

impl ChainMaster {
    /// `timeout` per LSS exchange, per Fastscan probe, and as the settle time of the enable line.
    pub fn new(timeout: Duration) -> Self {
        ChainMaster {
            timeout,
            next_id: 1,
            count: 0,
            phase: ChainPhase::Idle,
            answered: false,
            deadline: None,
            fastscan: FastscanMaster::new(timeout),
            out: heapless::Deque::new(),
            events: heapless::Deque::new(),
        }
    }

    /// Start assigning from `first_id` (normally 1).
    pub fn start(&mut self, now: Instant, first_id: NodeId) {
        self.next_id = first_id.get();
        self.count = 0;
        self.identify(now);
    }

    /// Is a scan running?
    pub fn is_busy(&self) -> bool {
        self.phase != ChainPhase::Idle
    }

    fn send(&mut self, r: LssRequest) {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        if let Some(f) = CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &b) {
            let _ = self.out.push_back(f);
        }
    }

    fn identify(&mut self, now: Instant) {
        self.phase = ChainPhase::Identify;
        self.answered = false;
        self.send(LssRequest::IdentifyNonConfigured);
        self.deadline = Some(now + self.timeout);
    }

    fn event(&mut self, e: ChainEvent) {
        let _ = self.events.push_back(e);
    }

    fn fail(&mut self) {
        self.phase = ChainPhase::Idle;
        self.deadline = None;
        let position = self.count + 1;
        self.event(ChainEvent::Failed { position });
    }

    /// Process a frame from the bus.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        if frame.cob_id() != Some(cob::LSS_SLAVE_TO_MASTER) {
            return;
        }
        match self.phase {
            ChainPhase::Idle | ChainPhase::Settle => {}
            ChainPhase::Identify => {
                if LssResponse::parse(frame.payload()) == LssResponse::IdentifyNonConfigured {
                    self.answered = true;
                }
            }
            ChainPhase::Fastscan => self.fastscan.handle_frame(now, frame),
            ChainPhase::Configure(address) => {
                if let LssResponse::Confirm {
                    cs: 0x11, error, ..
                } = LssResponse::parse(frame.payload())
                {
                    let node = NodeId::new(self.next_id);
                    match (error, node) {
                        (0, Some(node)) => {
                            self.send(LssRequest::SwitchGlobal {
                                configuration: false,
                            });
                            self.event(ChainEvent::Assigned { node, address });
                            self.count += 1;
                            if self.next_id >= 127 {
                                self.phase = ChainPhase::Idle;
                                self.deadline = None;
                                let count = self.count;
                                self.event(ChainEvent::Finished { count });
                            } else {
                                self.next_id += 1;
                                self.phase = ChainPhase::Settle;
                                self.deadline = Some(now + self.timeout);
                            }
                        }
                        _ => self.fail(),
                    }
                }
            }
        }
    }

    /// Deadlines of the identify / configure exchanges and of Fastscan probes.
    pub fn handle_timeout(&mut self, now: Instant) {
        match self.phase {
            ChainPhase::Fastscan => {
                self.fastscan.handle_timeout(now);
                match self.fastscan.poll_result() {
                    Some(FastscanResult::Found(address)) => {
                        self.phase = ChainPhase::Configure(address);
                        self.send(LssRequest::ConfigureNodeId {
                            node_id: self.next_id,
                        });
                        self.deadline = Some(now + self.timeout);
                    }
                    Some(_) => self.fail(),
                    None => {}
                }
            }
            _ if self.deadline.is_none_or(|d| now < d) => {}
            ChainPhase::Identify => {
                if self.answered {
                    self.phase = ChainPhase::Fastscan;
                    self.deadline = None;
                    self.fastscan.start(now);
                } else {
                    self.phase = ChainPhase::Idle;
                    self.deadline = None;
                    let count = self.count;
                    self.event(ChainEvent::Finished { count });
                }
            }
            ChainPhase::Settle => self.identify(now),
            ChainPhase::Configure(_) => self.fail(),
            ChainPhase::Idle => self.deadline = None,
        }
    }

    /// Next deadline.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        match self.phase {
            ChainPhase::Fastscan => self.fastscan.poll_timeout(),
            _ => self.deadline,
        }
    }

    /// Next frame.
    #[must_use]
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.out
            .pop_front()
            .or_else(|| self.fastscan.poll_transmit())
    }

    /// Next event.
    #[must_use]
    pub fn poll_event(&mut self) -> Option<ChainEvent> {
        self.events.pop_front()
    }
}

/// A periodic *identify non-configured remote slave* (CiA 305 cs 0x4C on 0x7E5; an
/// unconfigured slave answers cs 0x50 on 0x7E4) while an arm runs: how the master notices a
/// module plugged in after commissioning. Such a module boots without node-ID and sends
/// nothing (no boot-up, no heartbeat) until an LSS master addresses it; only one whose chain
/// input is asserted answers (chain rule 1), which a re-plugged module's configured proximal
/// neighbour provides. The request is 8 data bytes: 135 bits worst case on the wire, once per
/// period. Sans-IO: time in, a frame when one is due, answers in; nothing allocated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UnconfiguredProbe {
    /// Probe period; `None`: off.
    period: Option<Duration>,
    /// When the next request is due.
    due: Instant,
    /// Requests handed out since [`Self::start`].
    sent: u64,
    /// An answer was seen since [`Self::start`].
    seen: bool,
}

impl Default for UnconfiguredProbe {
    fn default() -> Self {
        Self::off()
    }
}

impl UnconfiguredProbe {
    /// Worst-case bits of one request on the wire (standard frame, 8 data bytes, stuffing and
    /// intermission included: `protocol::wire::bit_time`).
    pub const REQUEST_BITS: u32 = 135;

    /// A probe that sends nothing.
    pub const fn off() -> Self {
        UnconfiguredProbe {
            period: None,
            due: Instant::ZERO,
            sent: 0,
            seen: false,
        }
    }

    /// Probes every `period` from `now` on (the first request one period after `now`);
    /// a zero period turns the probe off. Forgets an answer seen before.
    pub fn start(&mut self, period: Duration, now: Instant) {
        *self = UnconfiguredProbe {
            period: (!period.is_zero()).then_some(period),
            due: now + period,
            sent: 0,
            seen: false,
        };
    }

    /// Stops probing.
    pub fn stop(&mut self) {
        self.period = None;
    }

    /// The probe period, if on.
    pub fn period(&self) -> Option<Duration> {
        self.period
    }

    /// Requests handed out since [`Self::start`].
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// When the next request is due (`None`: off).
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.period.map(|_| self.due)
    }

    /// The request frame if one is due at `now`; the next is then due one period after `now`
    /// (a late call does not send a burst).
    pub fn poll_request(&mut self, now: Instant) -> Option<CanFrame> {
        let period = self.period?;
        if now < self.due {
            return None;
        }
        self.due = now + period;
        self.sent += 1;
        let mut b = [0u8; 8];
        LssRequest::IdentifyNonConfigured.emit(&mut b);
        CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &b)
    }

    /// Feeds a received frame; `true` for the first answer of an unconfigured slave (cs 0x50
    /// on 0x7E4) since [`Self::start`] — later answers return `false` (one report per change;
    /// the caller re-commissions and starts again). Ignored while off.
    pub fn handle_frame(&mut self, frame: &CanFrame) -> bool {
        if self.period.is_none()
            || self.seen
            || frame.cob_id() != Some(cob::LSS_SLAVE_TO_MASTER)
            || LssResponse::parse(frame.payload()) != LssResponse::IdentifyNonConfigured
        {
            return false;
        }
        self.seen = true;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(r: LssRequest) -> CanFrame {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &b).unwrap()
    }

    #[test]
    fn reset_communication_applies_the_pending_node_id() {
        let address = LssAddress::from_parts([1, 2, 3, 4]);
        let mut s = LssSlave::new(address, NodeId::new(3), false);
        s.set_chain_input(true);
        // Nothing pending: nothing changes.
        assert_eq!(s.apply_pending(), None);
        for part in 0..4u8 {
            s.handle_frame(&req(LssRequest::SwitchSelective {
                part,
                value: address.part(part).unwrap(),
            }));
        }
        assert_eq!(s.mode(), LssMode::Configuration);
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 42 }));
        s.handle_frame(&req(LssRequest::SwitchGlobal {
            configuration: false,
        }));
        // A configured slave keeps its node-ID on the switch to waiting…
        assert_eq!(s.node_id(), NodeId::new(3));
        // …and takes the pending one at reset communication.
        assert_eq!(
            s.apply_pending(),
            Some(LssEvent::NodeIdActivated(NodeId::new(42).unwrap()))
        );
        assert_eq!(s.node_id(), NodeId::new(42));
        assert_eq!(s.apply_pending(), None);
        // Pending 0xFF (configured while in configuration state, no switch): un-configures.
        s.handle_frame(&req(LssRequest::SwitchGlobal {
            configuration: true,
        }));
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 0xFF }));
        assert_eq!(s.apply_pending(), Some(LssEvent::Unconfigured));
        assert_eq!(s.node_id(), None);
        assert!(!s.chain_output());
    }

    fn confirm_11() -> CanFrame {
        let mut b = [0u8; 8];
        LssResponse::Confirm {
            cs: 0x11,
            error: 0,
            spec: 0,
        }
        .emit(&mut b);
        CanFrame::new_standard(cob::LSS_SLAVE_TO_MASTER, &b).unwrap()
    }

    #[test]
    fn enabled_unconfigured_slave_takes_a_node_id_in_waiting_state() {
        let address = LssAddress::from_parts([1, 2, 3, 4]);
        let mut s = LssSlave::new(address, None, false);
        // Input deasserted: ignored.
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 5 }));
        assert_eq!((s.poll_transmit(), s.poll_event()), (None, None));
        s.set_chain_input(true);
        // Not armed yet: the frame handled right after the input rose could be the one that
        // enabled it (rule 7).
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 4 }));
        assert_eq!((s.poll_transmit(), s.poll_event()), (None, None));
        // 0xFF is not a node-ID to take.
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 0xFF }));
        assert_eq!((s.poll_transmit(), s.poll_event()), (None, None));
        assert_eq!(s.mode(), LssMode::Waiting);
        // Deasserting the input disarms; the arming frame (0x7E5, no data) arms again.
        s.set_chain_input(false);
        s.set_chain_input(true);
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 4 }));
        assert_eq!((s.poll_transmit(), s.poll_event()), (None, None));
        s.set_chain_input(false);
        s.set_chain_input(true);
        s.handle_frame(&CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &[]).unwrap());
        assert_eq!((s.poll_transmit(), s.poll_event()), (None, None));
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 5 }));
        assert_eq!(
            s.poll_transmit(),
            CanFrame::new_standard(0x7E4, &[0x11, 0, 0, 5, 0, 0, 0, 0])
        );
        assert_eq!(
            s.poll_event(),
            Some(LssEvent::NodeIdActivated(NodeId::new(5).unwrap()))
        );
        assert_eq!(s.node_id(), NodeId::new(5));
        assert!(s.chain_output());
        assert_eq!(s.mode(), LssMode::Waiting);
        // Now configured: a further configure node-ID in waiting state is ignored (CiA 305).
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 6 }));
        assert_eq!((s.poll_transmit(), s.poll_event()), (None, None));
        assert_eq!(s.node_id(), NodeId::new(5));
        assert_eq!(s.apply_pending(), None);
    }

    #[test]
    fn chain_rule_is_disarmed_while_another_slave_is_selected() {
        let address = LssAddress::from_parts([1, 2, 3, 4]);
        let other = LssAddress::from_parts([1, 2, 3, 9]);
        let mut s = LssSlave::new(address, None, false);
        s.set_chain_input(true);
        s.handle_frame(&CanFrame::new_standard(cob::LSS_MASTER_TO_SLAVE, &[]).unwrap());
        for part in 0..4u8 {
            s.handle_frame(&req(LssRequest::SwitchSelective {
                part,
                value: other.part(part).unwrap(),
            }));
        }
        assert_eq!(s.poll_transmit(), None);
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 5 }));
        assert_eq!((s.poll_transmit(), s.poll_event()), (None, None));
        // A Fastscan confirmation of another slave's serial disarms it too.
        s.handle_frame(&req(LssRequest::SwitchGlobal {
            configuration: false,
        }));
        s.handle_frame(&req(LssRequest::Fastscan {
            id_number: 9,
            bit_checked: 0,
            sub: 3,
            next: 0,
        }));
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 5 }));
        assert_eq!((s.poll_transmit(), s.poll_event()), (None, None));
        // Switch state global ends the selection: armed again.
        s.handle_frame(&req(LssRequest::SwitchGlobal {
            configuration: false,
        }));
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 5 }));
        assert_eq!(
            s.poll_transmit(),
            CanFrame::new_standard(0x7E4, &[0x11, 0, 0, 5, 0, 0, 0, 0])
        );
        assert_eq!(s.node_id(), NodeId::new(5));
    }

    #[test]
    fn fastscan_and_selective_switching_still_follow_cia_305() {
        let address = LssAddress::from_parts([0x0A, 0x1B, 0x2C, 0x3D]);
        let mut s = LssSlave::new(address, None, false);
        s.set_chain_input(true);
        let mut m = FastscanMaster::new(Duration::from_millis(1));
        let mut now = Instant::ZERO;
        m.start(now);
        let mut result = None;
        for _ in 0..200 {
            while let Some(f) = m.poll_transmit() {
                s.handle_frame(&f);
                if let Some(r) = s.poll_transmit() {
                    m.handle_frame(now, &r);
                }
            }
            now += Duration::from_millis(1);
            m.handle_timeout(now);
            if let Some(r) = m.poll_result() {
                result = Some(r);
                break;
            }
        }
        assert_eq!(result, Some(FastscanResult::Found(address)));
        assert_eq!(s.mode(), LssMode::Configuration);
        // Selected by Fastscan: the standard path (pending until switch state global waiting).
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 7 }));
        assert_eq!(s.poll_transmit(), Some(confirm_11()));
        assert_eq!(s.node_id(), None);
        s.handle_frame(&req(LssRequest::SwitchGlobal {
            configuration: false,
        }));
        assert_eq!(s.node_id(), NodeId::new(7));
        // Selective switching of a configured slave, then a new node-ID at reset communication.
        for part in 0..4u8 {
            s.handle_frame(&req(LssRequest::SwitchSelective {
                part,
                value: address.part(part).unwrap(),
            }));
        }
        assert_eq!(s.mode(), LssMode::Configuration);
        assert!(s.poll_transmit().is_some());
        s.handle_frame(&req(LssRequest::ConfigureNodeId { node_id: 8 }));
        assert_eq!(s.poll_transmit(), Some(confirm_11()));
        assert_eq!(s.node_id(), NodeId::new(7));
    }

    #[test]
    fn unconfigured_probe_sends_on_its_period_and_reports_one_answer() {
        let ms = Duration::from_millis;
        let t0 = Instant::ZERO + ms(1000);
        let mut p = UnconfiguredProbe::off();
        assert_eq!(p.poll_request(t0 + ms(10_000)), None, "off sends nothing");
        p.start(ms(200), t0);
        assert_eq!(p.poll_timeout(), Some(t0 + ms(200)));
        assert_eq!(p.poll_request(t0 + ms(199)), None);
        let f = p.poll_request(t0 + ms(200)).unwrap();
        assert_eq!(f.cob_id(), Some(0x7E5));
        assert_eq!(f.payload(), &[0x4C, 0, 0, 0, 0, 0, 0, 0]);
        // A late call: one request, the next one period after it (no burst).
        assert!(p.poll_request(t0 + ms(1000)).is_some());
        assert_eq!(p.poll_request(t0 + ms(1100)), None);
        assert_eq!(p.poll_timeout(), Some(t0 + ms(1200)));
        assert_eq!(p.sent(), 2);
        // The answer of an unconfigured slave, from a real slave: reported once.
        let mut s = LssSlave::new(LssAddress::from_parts([1, 2, 3, 4]), None, false);
        s.set_chain_input(true);
        s.handle_frame(&f);
        let answer = s.poll_transmit().unwrap();
        assert_eq!(answer.cob_id(), Some(0x7E4));
        assert_eq!(answer.payload()[0], 0x50);
        let other = CanFrame::new_standard(0x7E4, &[0x4F, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        assert!(!p.handle_frame(&other), "identify-slave answer is not 0x50");
        assert!(p.handle_frame(&answer));
        assert!(!p.handle_frame(&answer), "one report per start");
        p.start(ms(200), t0);
        assert!(p.handle_frame(&answer), "a new start reports again");
        // A configured slave does not answer.
        let mut c = LssSlave::new(LssAddress::from_parts([1, 2, 3, 5]), NodeId::new(4), false);
        c.set_chain_input(true);
        c.handle_frame(&f);
        assert_eq!(c.poll_transmit(), None);
        p.stop();
        assert!(!p.handle_frame(&answer), "off ignores answers");
        assert_eq!(p.poll_timeout(), None);
    }

    #[test]
    fn unconfigured_probe_request_bits_match_the_wire() {
        let mut p = UnconfiguredProbe::off();
        p.start(Duration::from_millis(1), Instant::ZERO);
        let f = p
            .poll_request(Instant::ZERO + Duration::from_millis(1))
            .unwrap();
        assert_eq!(
            crate::wire::bit_time::frame_bits(&f, true),
            UnconfiguredProbe::REQUEST_BITS
        );
    }
}
