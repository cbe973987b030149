//! A scripted CAN node for transport tests (shared by `sim/tests/bus_python.rs`, `bus_socketcand.rs` and
//! `tests/tests/bus_host_backends.rs` via `#[path]`): node 5 answers every 0x605 frame with 0x585
//! carrying the same data, and sends heartbeat 0x705 (pre-operational … here 0x05) every 50 ms.

use embedded_can::nb::Can;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::bus::{BusConfig, NodeConfig};
use sim::port::SimCanPort;
use sim::world::{Device, DeviceCtx, World};

/// Node 5: echo 0x605 → 0x585, heartbeat 0x705 every 50 ms.
pub struct Node5 {
    port: SimCanPort,
    next_hb: Instant,
}

impl Device for Node5 {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        while let Ok(rx) = self.port.receive() {
            if rx.cob_id() == Some(0x605) {
                let _ = self
                    .port
                    .transmit(&CanFrame::new_standard(0x585, rx.payload()).unwrap());
            }
        }
        if now >= self.next_hb {
            let _ = self
                .port
                .transmit(&CanFrame::new_standard(0x705, &[0x05]).unwrap());
            self.next_hb = now + Duration::from_millis(50);
        }
        Some(self.next_hb)
    }
}

/// A world at 1 Mbit/s with node 5 attached, seeded.
pub fn world_with_node5(seed: u64) -> World {
    let mut w = World::new(seed, BusConfig::default());
    let port = w.attach_port(NodeConfig::named("node5"));
    let node = port.node();
    w.add_device(
        Box::new(Node5 {
            port,
            next_hb: Instant::ZERO,
        }),
        Some(node),
    );
    w
}
