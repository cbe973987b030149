//! The in-process simulated bus as a [`CanBus`]: `sim::world::SimBusClient` (virtual time; waiting
//! advances the simulation) and `sim::assembly::SimAssembly` (a simulated assembly's host endpoint).
//!
//! `CanBus` belongs to `modrob-canopen` and the endpoints to `sim`, so the adapter is a wrapper:
//! [`SimBus`] around any [`SimEndpoint`] (owned or `&mut`). It dereferences to the endpoint, so
//! `SimBus(asm).world()` and the other simulator calls work through it unchanged.

use core::ops::{Deref, DerefMut};

use modrob_canopen::bus::{BusError, CanBus};
use protocol::time::Instant;
use protocol::wire::CanFrame;
use sim::assembly::SimAssembly;
use sim::world::{ClientError, SimBusClient};

fn map(e: ClientError) -> BusError {
    match e {
        ClientError::BusOff => BusError::BusOff,
        ClientError::Overrun => BusError::Overrun,
        ClientError::SendQueueFull(_) => BusError::TxFull,
        ClientError::Disconnected => BusError::Closed("simulated bus".into()),
    }
}

/// A host endpoint of the simulated bus (the calls [`SimBus`] forwards to).
pub trait SimEndpoint {
    /// Queues `frame` (`SimBusClient::send`).
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), ClientError>;
    /// The next frame received until `deadline`, virtual time (`SimBusClient::recv`).
    fn recv_frame(&mut self, deadline: Instant) -> Result<Option<CanFrame>, ClientError>;
    /// Virtual time.
    fn bus_now(&self) -> Instant;
}

impl SimEndpoint for SimBusClient {
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), ClientError> {
        SimBusClient::send(self, frame)
    }
    fn recv_frame(&mut self, deadline: Instant) -> Result<Option<CanFrame>, ClientError> {
        SimBusClient::recv(self, deadline)
    }
    fn bus_now(&self) -> Instant {
        SimBusClient::now(self)
    }
}

impl SimEndpoint for SimAssembly {
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), ClientError> {
        self.client().send(frame)
    }
    fn recv_frame(&mut self, deadline: Instant) -> Result<Option<CanFrame>, ClientError> {
        self.client().recv(deadline)
    }
    fn bus_now(&self) -> Instant {
        SimAssembly::now(self)
    }
}

impl<T: SimEndpoint + ?Sized> SimEndpoint for &mut T {
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), ClientError> {
        (**self).send_frame(frame)
    }
    fn recv_frame(&mut self, deadline: Instant) -> Result<Option<CanFrame>, ClientError> {
        (**self).recv_frame(deadline)
    }
    fn bus_now(&self) -> Instant {
        (**self).bus_now()
    }
}

/// A simulated-bus endpoint as the CANopen master's [`CanBus`]: `SimBus(assembly)`,
/// `SimBus(&mut assembly)` or `SimBus(client)`.
pub struct SimBus<T>(pub T);

impl<T: SimEndpoint> CanBus for SimBus<T> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.0.send_frame(frame).map_err(map)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        self.0.recv_frame(deadline).map_err(map)
    }
    fn now(&self) -> Instant {
        self.0.bus_now()
    }
}

impl<T> Deref for SimBus<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.0
    }
}

impl<T> DerefMut for SimBus<T> {
    fn deref_mut(&mut self) -> &mut T {
        &mut self.0
    }
}
