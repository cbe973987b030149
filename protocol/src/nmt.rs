//! NMT (network management, CiA 301 §7.2.8): module control commands and the slave state machine.
//!
//! ```text
//!  power-on / reset ──► Initialising ──(boot-up frame 0x700+id [00])──► Pre-operational
//!  Pre-operational ◄──0x80──► Operational ◄──0x01/0x02──► Stopped   (0x01 start, 0x02 stop, 0x80 pre-op
//!  from any state); 0x81 reset node / 0x82 reset communication ⇒ Initialising ⇒ boot-up again.
//! ```
//! In Stopped only NMT and heartbeat are served (no SDO, no PDO); in Pre-operational SDO but no PDO.

use crate::cob::{self, NodeId};
use crate::wire::CanFrame;

/// NMT command specifiers (byte 0 of COB-ID 0x000).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum NmtCommand {
    /// 0x01 start remote node → Operational.
    Start,
    /// 0x02 stop remote node → Stopped.
    Stop,
    /// 0x80 enter pre-operational.
    EnterPreOperational,
    /// 0x81 reset node (application + communication parameters).
    ResetNode,
    /// 0x82 reset communication parameters.
    ResetCommunication,
    /// Anything else, kept.
    Unknown(u8),
}

impl NmtCommand {
    /// Wire value.
    pub const fn code(self) -> u8 {
        match self {
            NmtCommand::Start => 0x01,
            NmtCommand::Stop => 0x02,
            NmtCommand::EnterPreOperational => 0x80,
            NmtCommand::ResetNode => 0x81,
            NmtCommand::ResetCommunication => 0x82,
            NmtCommand::Unknown(c) => c,
        }
    }
    /// From the wire value.
    pub const fn from_code(c: u8) -> Self {
        match c {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::EnterPreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            c => NmtCommand::Unknown(c),
        }
    }
}

/// An NMT module-control message: `[command, node]`, node 0 = all nodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct NmtRequest {
    /// The command.
    pub command: NmtCommand,
    /// Addressed node-ID, 0 for broadcast.
    pub target: u8,
}

impl NmtRequest {
    /// Decode a frame on COB-ID 0x000 with 2 data bytes; `None` otherwise.
    pub fn parse(frame: &CanFrame) -> Option<Self> {
        match (frame.cob_id(), frame.payload()) {
            (Some(cob::NMT), &[c, target]) => Some(NmtRequest {
                command: NmtCommand::from_code(c),
                target,
            }),
            _ => None,
        }
    }
    /// Encode as a frame on COB-ID 0x000.
    pub fn to_frame(&self) -> Option<CanFrame> {
        CanFrame::new_standard(cob::NMT, &[self.command.code(), self.target])
    }
    /// Does it address `node`?
    pub fn addresses(&self, node: NodeId) -> bool {
        self.target == 0 || self.target == node.get()
    }
}

/// NMT slave states, with their heartbeat byte.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum NmtState {
    /// Initialising (boot-up message byte 0x00).
    Initialising,
    /// Stopped (0x04).
    Stopped,
    /// Operational (0x05).
    Operational,
    /// Pre-operational (0x7F).
    PreOperational,
}

impl NmtState {
    /// Heartbeat byte.
    pub const fn code(self) -> u8 {
        match self {
            NmtState::Initialising => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }
    /// From a heartbeat byte (bit 7 is the guarding toggle and ignored). `None` for other values.
    pub const fn from_code(c: u8) -> Option<Self> {
        match c & 0x7F {
            0x00 => Some(NmtState::Initialising),
            0x04 => Some(NmtState::Stopped),
            0x05 => Some(NmtState::Operational),
            0x7F => Some(NmtState::PreOperational),
            _ => None,
        }
    }
    /// SDO is served in this state.
    pub const fn sdo_allowed(self) -> bool {
        matches!(self, NmtState::PreOperational | NmtState::Operational)
    }
    /// PDOs are exchanged in this state.
    pub const fn pdo_allowed(self) -> bool {
        matches!(self, NmtState::Operational)
    }
}

/// What the application must act on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum NmtEvent {
    /// The state changed.
    StateChanged {
        /// Old state.
        from: NmtState,
        /// New state.
        to: NmtState,
    },
    /// Reset node requested: reset application and communication parameters, then call
    /// [`NmtSlave::boot`].
    ResetNode,
    /// Reset communication requested: reset communication parameters (node-ID may change), then call
    /// [`NmtSlave::boot`].
    ResetCommunication,
}

/// The NMT slave of one node.
#[derive(Clone, Debug)]
pub struct NmtSlave {
    node: NodeId,
    state: NmtState,
    out: Option<CanFrame>,
    event: Option<NmtEvent>,
}

impl NmtSlave {
    /// A slave in Initialising; call [`Self::boot`] when the device is ready.
    pub fn new(node: NodeId) -> Self {
        NmtSlave {
            node,
            state: NmtState::Initialising,
            out: None,
            event: None,
        }
    }

    /// Current state.
    pub fn state(&self) -> NmtState {
        self.state
    }

    /// Node-ID.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// Finish initialisation (possibly with a new node-ID): queue the boot-up frame, enter Pre-operational.
    pub fn boot(&mut self, node: NodeId) {
        self.node = node;
        self.out = CanFrame::new_standard(cob::heartbeat(node), &[0x00]);
        self.set(NmtState::PreOperational);
    }

    fn set(&mut self, to: NmtState) {
        if to != self.state {
            self.event = Some(NmtEvent::StateChanged {
                from: self.state,
                to,
            });
            self.state = to;
        }
    }

    /// Process a frame; only NMT commands for this node (or all) are looked at.
    pub fn handle_frame(&mut self, frame: &CanFrame) {
        let Some(req) = NmtRequest::parse(frame) else {
            return;
        };
        if !req.addresses(self.node) || self.state == NmtState::Initialising {
            return;
        }
        match req.command {
            NmtCommand::Start => self.set(NmtState::Operational),
            NmtCommand::Stop => self.set(NmtState::Stopped),
            NmtCommand::EnterPreOperational => self.set(NmtState::PreOperational),
            NmtCommand::ResetNode => {
                self.state = NmtState::Initialising;
                self.event = Some(NmtEvent::ResetNode);
            }
            NmtCommand::ResetCommunication => {
                self.state = NmtState::Initialising;
                self.event = Some(NmtEvent::ResetCommunication);
            }
            NmtCommand::Unknown(_) => {}
        }
    }

    /// Frame to send (the boot-up message).
    #[must_use]
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.out.take()
    }

    /// Latest event.
    #[must_use]
    pub fn poll_event(&mut self) -> Option<NmtEvent> {
        self.event.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nmt(c: u8, t: u8) -> CanFrame {
        CanFrame::new_standard(0, &[c, t]).unwrap()
    }

    #[test]
    fn slave_state_machine() {
        let n = NodeId::new(3).unwrap();
        let mut s = NmtSlave::new(n);
        s.handle_frame(&nmt(0x01, 0));
        assert_eq!(
            s.state(),
            NmtState::Initialising,
            "ignores commands before boot"
        );
        s.boot(n);
        let b = s.poll_transmit().unwrap();
        assert_eq!((b.cob_id(), b.payload()), (Some(0x703), &[0u8][..]));
        assert_eq!(s.state(), NmtState::PreOperational);
        s.handle_frame(&nmt(0x01, 4));
        assert_eq!(s.state(), NmtState::PreOperational, "other node");
        s.handle_frame(&nmt(0x01, 3));
        assert_eq!(s.state(), NmtState::Operational);
        assert!(s.state().pdo_allowed());
        s.handle_frame(&nmt(0x02, 0));
        assert_eq!(s.state(), NmtState::Stopped);
        assert!(!s.state().sdo_allowed());
        s.handle_frame(&nmt(0x80, 0));
        assert_eq!(s.state(), NmtState::PreOperational);
        let _ = s.poll_event();
        s.handle_frame(&nmt(0x82, 3));
        assert_eq!(s.poll_event(), Some(NmtEvent::ResetCommunication));
        assert_eq!(s.state(), NmtState::Initialising);
        s.boot(NodeId::new(9).unwrap());
        assert_eq!(s.poll_transmit().unwrap().cob_id(), Some(0x709));
        s.handle_frame(&nmt(0x81, 0));
        assert_eq!(s.poll_event(), Some(NmtEvent::ResetNode));
        assert_eq!(
            NmtRequest {
                command: NmtCommand::Start,
                target: 5
            }
            .to_frame()
            .unwrap()
            .payload(),
            &[1, 5]
        );
        assert_eq!(NmtCommand::from_code(0x42), NmtCommand::Unknown(0x42));
    }
}
