//! Hostile bus nodes for tests of the host's robustness (`modrob sim --jam-sdo`, `--flood-id`).
//!
//! * [`SdoJammer`]: a module that, once its record upload started, stops serving it (its
//!   firmware stalls for good) and instead keeps sending block segments out of sequence on its
//!   SDO channel (0x580 + node) — frames an SDO client must ignore, and must not let keep the
//!   transfer alive. It answers every later block upload initiate as the module would (so each
//!   retry of the client gets as far as the first), and stops sending after an abort.
//! * [`Flooder`]: a node sending one frame with a fixed identifier every period (a busy or
//!   babbling bus).

use std::rc::Rc;

use embedded_can::nb::Can as _;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use crate::assembly::SimAssembly;
use crate::bus::NodeConfig;
use crate::module::ModuleHandle;
use crate::port::SimCanPort;
use crate::world::{Device, DeviceCtx};

/// See the module docs.
pub struct SdoJammer {
    port: SimCanPort,
    module: Rc<ModuleHandle>,
    node: u8,
    period: Duration,
    stalled: bool,
    jamming: bool,
    answer: Option<CanFrame>,
}

impl SdoJammer {
    /// Adds a jammer for module `k` (chain index; it gets node-ID `k + 1` by chain addressing)
    /// to `asm`, sending every `period` once the host started a block upload from that node.
    pub fn attach(asm: &mut SimAssembly, k: usize, period: Duration) -> Option<()> {
        let module = asm.module_shared(k)?;
        let node = u8::try_from(k + 1).ok().filter(|n| *n <= 127)?;
        let world = asm.client().world_mut();
        let port = world.attach_port(NodeConfig::named("sdo-jammer"));
        let handle = port.node();
        world.add_device(
            Box::new(SdoJammer {
                port,
                module,
                node,
                period,
                stalled: false,
                jamming: false,
                answer: None,
            }),
            Some(handle),
        );
        Some(())
    }
}

impl Device for SdoJammer {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        while let Ok(f) = self.port.receive() {
            if f.raw_id() != 0x600 + u32::from(self.node) {
                continue;
            }
            let p = f.payload();
            match p.first() {
                // Block upload start: the module stalls, the jam begins.
                Some(0xA3) => {
                    self.stalled = true;
                    self.jamming = true;
                }
                // Abort: the jam pauses (what is still queued is withdrawn).
                Some(0x80) => {
                    self.jamming = false;
                    self.port.abort_pending();
                }
                // A new block upload initiate (a retry): answered as the module would
                // (block upload, CRC, 187 bytes).
                Some(0xA4) if self.stalled && p.len() >= 4 => {
                    self.answer = CanFrame::new_standard(
                        0x580 + u16::from(self.node),
                        &[0xC6, p[1], p[2], p[3], 187, 0, 0, 0],
                    );
                }
                _ => {}
            }
        }
        if self.stalled {
            self.module.stall_until(now + Duration::from_secs(3600));
        }
        if let Some(a) = self.answer
            && self.port.transmit(&a).is_ok()
        {
            self.answer = None;
        }
        if !self.jamming {
            return self.answer.map(|_| now + self.period);
        }
        // Sequence number 5, not the last: never the expected 1 (nothing is ever acknowledged).
        if let Some(f) = CanFrame::new_standard(
            0x580 + u16::from(self.node),
            &[0x05, 0xDE, 0xAD, 0xBE, 0xEF, 0x00, 0x00, 0x00],
        ) {
            let _ = self.port.transmit(&f);
        }
        Some(now + self.period)
    }
}

/// See the module docs.
pub struct Flooder {
    port: SimCanPort,
    frame: CanFrame,
    period: Duration,
}

impl Flooder {
    /// Adds a node to `asm` that sends a frame with identifier `id` (8 bytes) every `period`.
    pub fn attach(asm: &mut SimAssembly, id: u16, period: Duration) -> Option<()> {
        let frame = CanFrame::new_standard(id, &[0x55; 8])?;
        let world = asm.client().world_mut();
        let port = world.attach_port(NodeConfig::named("flooder"));
        let handle = port.node();
        world.add_device(
            Box::new(Flooder {
                port,
                frame,
                period,
            }),
            Some(handle),
        );
        Some(())
    }
}

impl Device for Flooder {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        while self.port.receive().is_ok() {}
        let _ = self.port.transmit(&self.frame);
        Some(now + self.period)
    }
}
