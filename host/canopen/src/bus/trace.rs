//! [`TraceBus`]: any [`CanBus`] whose every frame — sent by the host or received by it — is
//! handed to a sink with the bus clock's time stamp (the host's clock: µs since the backend was
//! opened on a real bus or socketcand). `modrob commission --trace` writes them as a candump log,
//! the format of the simulator's trace; unlike the simulator's (every frame on the wire), this
//! is what the host saw: frames it sent stamped when queued, frames received when read.

use protocol::time::Instant;
use protocol::wire::CanFrame;

use super::{BusError, CanBus};

/// Which way a traced frame went.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// Sent by the host.
    Sent,
    /// Received by the host.
    Received,
}

/// `bus` with every frame handed to `sink(time, direction, frame)`.
pub struct TraceBus<B, F> {
    /// The bus.
    pub bus: B,
    sink: F,
}

impl<B: CanBus, F: FnMut(Instant, Direction, &CanFrame)> TraceBus<B, F> {
    /// Traces `bus` into `sink`.
    pub fn new(bus: B, sink: F) -> Self {
        TraceBus { bus, sink }
    }
}

impl<B: CanBus, F: FnMut(Instant, Direction, &CanFrame)> CanBus for TraceBus<B, F> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let t = self.bus.now();
        self.bus.send(frame)?;
        (self.sink)(t, Direction::Sent, frame);
        Ok(())
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        let f = self.bus.recv(deadline)?;
        if let Some(f) = &f {
            let t = self.bus.now();
            (self.sink)(t, Direction::Received, f);
        }
        Ok(f)
    }

    fn now(&self) -> Instant {
        self.bus.now()
    }

    fn echoes(&self) -> bool {
        self.bus.echoes()
    }

    fn wall_clock(&self) -> bool {
        self.bus.wall_clock()
    }

    /// Echoes are not traced (the frame was traced when it was sent).
    fn recv_timed(&mut self, deadline: Instant) -> Result<Option<super::Received>, BusError> {
        let r = self.bus.recv_timed(deadline)?;
        if let Some(r) = &r
            && !r.echo
        {
            let t = self.bus.now();
            (self.sink)(t, Direction::Received, &r.frame);
        }
        Ok(r)
    }
}
