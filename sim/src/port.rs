//! The per-node CAN controller the firmware talks to: `embedded_can::nb::Can` over a [`SimBus`] node.
//!
//! Behaves like a bxCAN/FDCAN driver in polling mode: [`transmit`](embedded_can::nb::Can::transmit)
//! puts the frame in one of the node's 3 mailboxes (`WouldBlock` when all are full; never
//! preempts a queued frame, so it always returns `Ok(None)`); [`receive`](embedded_can::nb::Can::receive)
//! pops the RX FIFO (`WouldBlock` when empty) and reports [`PortError::Overrun`] once after frames
//! were lost to a full FIFO.

use std::cell::RefCell;
use std::rc::Rc;

use embedded_can::ErrorKind;
use protocol::wire::CanFrame;

use crate::bus::{LinkState, NodeHandle, RxError, SimBus, TxError};

/// Errors of the simulated controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PortError {
    /// Frames were lost because the RX FIFO was full (reported once).
    #[error("RX FIFO overrun")]
    Overrun,
    /// The controller is bus-off; nothing is sent or received until recovery.
    #[error("controller is bus-off")]
    BusOff,
    /// The node is unplugged from the bus.
    #[error("node is disconnected")]
    Disconnected,
}

impl embedded_can::Error for PortError {
    fn kind(&self) -> ErrorKind {
        match self {
            PortError::Overrun => ErrorKind::Overrun,
            PortError::BusOff | PortError::Disconnected => ErrorKind::Other,
        }
    }
}

/// One node's controller. Cheap to clone (a shared handle to the same node).
#[derive(Clone, Debug)]
pub struct SimCanPort {
    bus: Rc<RefCell<SimBus>>,
    node: NodeHandle,
}

impl SimCanPort {
    /// A port on an already attached `node` of `bus`.
    pub fn new(bus: Rc<RefCell<SimBus>>, node: NodeHandle) -> Self {
        SimCanPort { bus, node }
    }

    /// The bus node behind this port.
    pub fn node(&self) -> NodeHandle {
        self.node
    }

    /// The shared bus (for fault injection or statistics from a test).
    pub fn bus(&self) -> &Rc<RefCell<SimBus>> {
        &self.bus
    }

    /// Link state of this node.
    pub fn link_state(&self) -> LinkState {
        self.bus.borrow().link_state(self.node)
    }

    /// Frames waiting in this node's mailboxes.
    pub fn tx_pending(&self) -> usize {
        self.bus.borrow().tx_pending(self.node)
    }

    /// Drops every frame waiting in the mailboxes (controller reset, e.g. at firmware reboot).
    pub fn abort_pending(&self) {
        self.bus.borrow_mut().abort_pending(self.node);
    }
}

impl embedded_can::nb::Can for SimCanPort {
    type Frame = CanFrame;
    type Error = PortError;

    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, PortError> {
        match self.bus.borrow_mut().try_transmit(self.node, frame) {
            Ok(()) => Ok(None),
            Err(TxError::MailboxesFull) => Err(nb::Error::WouldBlock),
            Err(TxError::BusOff) => Err(nb::Error::Other(PortError::BusOff)),
            Err(TxError::Disconnected) => Err(nb::Error::Other(PortError::Disconnected)),
        }
    }

    fn receive(&mut self) -> nb::Result<CanFrame, PortError> {
        match self.bus.borrow_mut().receive(self.node) {
            Ok(Some(f)) => Ok(f),
            // Bus-off is reported by `transmit` only, so a drain loop always terminates.
            Ok(None) => Err(nb::Error::WouldBlock),
            Err(RxError::Overrun) => Err(nb::Error::Other(PortError::Overrun)),
        }
    }
}
