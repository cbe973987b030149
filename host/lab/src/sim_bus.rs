//! The in-process simulated bus as a [`CanBus`]: `sim::world::SimBusClient` (virtual time; waiting
//! advances the simulation) and `sim::assembly::SimAssembly` (a simulated assembly's host endpoint).

use protocol::time::Instant;
use protocol::wire::CanFrame;
use sim::assembly::SimAssembly;
use sim::world::{ClientError, SimBusClient};

use super::{BusError, CanBus};

fn map(e: ClientError) -> BusError {
    match e {
        ClientError::BusOff => BusError::BusOff,
        ClientError::Overrun => BusError::Overrun,
        ClientError::SendQueueFull(_) => BusError::TxFull,
        ClientError::Disconnected => BusError::Closed("simulated bus".into()),
    }
}

impl CanBus for SimBusClient {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        SimBusClient::send(self, frame).map_err(map)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        SimBusClient::recv(self, deadline).map_err(map)
    }
    fn now(&self) -> Instant {
        SimBusClient::now(self)
    }
}

impl CanBus for SimAssembly {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.client().send(frame).map_err(map)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        self.client().recv(deadline).map_err(map)
    }
    fn now(&self) -> Instant {
        SimAssembly::now(self)
    }
}
