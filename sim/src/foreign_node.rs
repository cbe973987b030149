//! A foreign CANopen node: a bus participant that is not a modrob module — a minimal NMT slave
//! at a fixed node-ID (no LSS, no daisy chain, no record object 0x2000), as another vendor's
//! sensor or gripper would be. It sends its boot-up at [`ForeignConfig::boot_at`], heartbeats
//! every [`ForeignConfig::heartbeat`] with its NMT state, boots up again on NMT reset node /
//! reset communication (addressed to it or to all), and answers every SDO upload or download
//! initiate on 0x600 + node-ID: 0x1000 (device type, [`ForeignConfig::device_type`]) and
//! 0x1018:1 (vendor-ID) expedited, everything else abort 0x06020000 (object does not exist).

use embedded_can::nb::Can;
use protocol::cob::{self, NodeId};
use protocol::heartbeat::HeartbeatProducer;
use protocol::nmt::{NmtEvent, NmtSlave};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use crate::port::SimCanPort;
use crate::world::{Device, DeviceCtx};

/// The foreign node's fixed settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ForeignConfig {
    /// Its node-ID (fixed: it takes no part in LSS).
    pub node: NodeId,
    /// Time of its first boot-up (power-on).
    pub boot_at: Instant,
    /// Producer heartbeat period.
    pub heartbeat: Duration,
    /// Value of its 0x1000.
    pub device_type: u32,
    /// Value of its 0x1018:1.
    pub vendor_id: u32,
}

/// The foreign node (see the module docs).
pub struct ForeignNode {
    port: SimCanPort,
    cfg: ForeignConfig,
    nmt: NmtSlave,
    hb: Option<HeartbeatProducer>,
    booted: bool,
}

impl ForeignNode {
    /// A foreign node on `port`.
    pub fn new(port: SimCanPort, cfg: ForeignConfig) -> ForeignNode {
        ForeignNode {
            port,
            cfg,
            nmt: NmtSlave::new(cfg.node),
            hb: None,
            booted: false,
        }
    }

    fn send(&mut self, f: Option<CanFrame>) {
        if let Some(f) = f {
            // A full mailbox drops the frame, as a real controller's would be lost on overrun.
            let _ = self.port.transmit(&f);
        }
    }

    fn boot(&mut self, now: Instant) {
        self.nmt.boot(self.cfg.node);
        let f = self.nmt.poll_transmit();
        self.send(f);
        let _ = self.nmt.poll_event();
        self.hb = Some(HeartbeatProducer::new(
            self.cfg.node,
            Some(self.cfg.heartbeat),
            now,
        ));
    }

    /// The answer to an SDO request (expedited, or abort 0x06020000).
    fn sdo_answer(&self, req: &[u8]) -> Option<CanFrame> {
        if req.len() != 8 {
            return None;
        }
        let (index, sub) = (u16::from_le_bytes([req[1], req[2]]), req[3]);
        let mut d = [0u8; 8];
        d[1..4].copy_from_slice(&req[1..4]);
        let value = match (req[0] >> 5, index, sub) {
            (2, 0x1000, 0) => Some(self.cfg.device_type),
            (2, 0x1018, 1) => Some(self.cfg.vendor_id),
            _ => None,
        };
        match value {
            Some(v) => {
                d[0] = 0x43; // expedited upload response, 4 bytes
                d[4..8].copy_from_slice(&v.to_le_bytes());
            }
            None => {
                d[0] = 0x80;
                d[4..8].copy_from_slice(&0x0602_0000u32.to_le_bytes());
            }
        }
        CanFrame::new_standard(cob::sdo_tx(self.cfg.node), &d)
    }
}

impl Device for ForeignNode {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        if now < self.cfg.boot_at {
            while self.port.receive().is_ok() {}
            return Some(self.cfg.boot_at);
        }
        if !self.booted {
            self.booted = true;
            self.boot(now);
        }
        while let Ok(f) = self.port.receive() {
            let id = f.raw_id();
            if id == u32::from(cob::NMT) {
                self.nmt.handle_frame(&f);
                if let Some(NmtEvent::ResetNode | NmtEvent::ResetCommunication) =
                    self.nmt.poll_event()
                {
                    self.boot(now);
                }
            } else if id == u32::from(cob::sdo_rx(self.cfg.node)) {
                let a = self.sdo_answer(f.payload());
                self.send(a);
            }
        }
        let state = self.nmt.state();
        if let Some(hb) = self.hb.as_mut() {
            hb.handle_timeout(now, state);
            let f = hb.poll_transmit();
            self.send(f);
        }
        self.hb.as_ref().and_then(HeartbeatProducer::poll_timeout)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::{BusConfig, NodeConfig};
    use crate::world::World;

    #[test]
    fn boots_sends_heartbeats_and_boots_again_on_reset_communication() {
        let mut w = World::new(1, BusConfig::default());
        let port = w.attach_port(NodeConfig::named("foreign"));
        let handle = port.node();
        let mut master = w.attach_port(NodeConfig::named("master"));
        w.bus().borrow_mut().enable_trace();
        let cfg = ForeignConfig {
            node: NodeId::new(42).unwrap(),
            boot_at: Instant::from_millis(5),
            heartbeat: Duration::from_millis(100),
            device_type: 0x0001_0191,
            vendor_id: 0x1234,
        };
        w.add_device(Box::new(ForeignNode::new(port, cfg)), Some(handle));
        w.run_until(Instant::from_millis(250));
        // NMT reset communication (all nodes), then an SDO read of 0x1000 and of 0x2000.
        master
            .transmit(&CanFrame::new_standard(0x000, &[0x82, 0]).unwrap())
            .unwrap();
        w.run_until(Instant::from_millis(260));
        let sdo = |i: u16| {
            let [lo, hi] = i.to_le_bytes();
            CanFrame::new_standard(0x600 + 42, &[0x40, lo, hi, 0, 0, 0, 0, 0]).unwrap()
        };
        master.transmit(&sdo(0x1000)).unwrap();
        w.run_until(Instant::from_millis(270));
        master.transmit(&sdo(0x2000)).unwrap();
        w.run_until(Instant::from_millis(280));
        let trace: Vec<(u64, u32, Vec<u8>)> = w
            .bus()
            .borrow_mut()
            .take_trace()
            .into_iter()
            .map(|t| {
                (
                    t.time.as_micros() / 1000,
                    t.frame.raw_id(),
                    t.frame.payload().to_vec(),
                )
            })
            .collect();
        let from_node: Vec<(u32, Vec<u8>)> = trace
            .iter()
            .filter(|(_, id, _)| *id == 0x72A || *id == 0x5AA)
            .map(|(_, id, d)| (*id, d.clone()))
            .collect();
        assert_eq!(
            from_node,
            vec![
                (0x72A, vec![0x00]),                                        // boot-up at 5 ms
                (0x72A, vec![0x7F]),                                        // heartbeat 105 ms
                (0x72A, vec![0x7F]),                                        // heartbeat 205 ms
                (0x72A, vec![0x00]),                                        // boot-up after reset
                (0x5AA, vec![0x43, 0x00, 0x10, 0, 0x91, 0x01, 0x01, 0x00]), // 0x1000
                (0x5AA, vec![0x80, 0x00, 0x20, 0, 0x00, 0x00, 0x02, 0x06]), // abort 0x06020000
            ],
            "{trace:?}"
        );
        assert_eq!(trace[0].0, 5, "{trace:?}");
    }
}
