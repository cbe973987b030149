//! A hostile node (the swarm campaign's; the targeted jammer and flooder are in [`crate::hostile`]): a bus participant that injects seeded, plausible-looking CANopen frames —
//! SDO requests to the modules' servers, forged SDO server answers to the master, LSS requests
//! and forged LSS answers, NMT commands — at a seeded rate (exponential inter-arrival times).
//!
//! What it does **not** forge (documented limit of the campaign, see the README's threat model):
//! CiA 402 drive objects (0x6040–0x60FF), the characterization unlock (0x2003), "save"
//! (0x1010), torque RPDOs and SYNC. CANopen has no authentication: a node that writes the
//! controlword and torque RPDOs *can* drive the arm, so such a node is outside what any master
//! can defend against; the campaign checks that the master is robust against everything else.
//!
//! Everything random derives from [`HostileConfig::seed`]; received frames are discarded.

use std::cell::Cell;
use std::rc::Rc;

use embedded_can::nb::Can;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use crate::port::SimCanPort;
use crate::rng::SimRng;
use crate::world::{Device, DeviceCtx};

/// What the hostile node injects, and when.
#[derive(Clone, Debug, PartialEq)]
pub struct HostileConfig {
    /// Seed of every choice.
    pub seed: u64,
    /// Mean frames per second (exponential inter-arrival); ≤ 0 = silent.
    pub rate_hz: f64,
    /// Relative weights of the frame kinds: SDO requests to servers (0x600 + n), forged SDO
    /// answers (0x580 + n), LSS requests (0x7E5), forged LSS answers (0x7E4), NMT (0x000), and
    /// forged SDO *initiate* answers for a random object (0x580 + n: 0x60, 0x41, 0x43, 0x4F) —
    /// frames a master's SDO client is expected to ignore, as a stale answer of an earlier
    /// attempt (a babbler of these keeps a client that restarts its timeout on every frame of
    /// the server's channel waiting forever).
    pub weights: [u32; 6],
    /// Node-IDs targeted: 1..=`nodes` (NMT also broadcasts, node 0).
    pub nodes: u8,
    /// First injection not before this time.
    pub start: Instant,
    /// No injection from this time on.
    pub stop: Instant,
}

/// Frames injected so far, per kind (same order as [`HostileConfig::weights`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HostileCounts {
    /// Frames per kind.
    pub sent: [u64; 6],
    /// Frames that found every mailbox full (dropped, not retried).
    pub blocked: u64,
}

impl HostileCounts {
    /// All frames sent.
    pub fn total(&self) -> u64 {
        self.sent.iter().sum()
    }
}

/// Objects a forged SDO request names (none of them enables a drive).
const OBJECTS: [(u16, u8); 9] = [
    (0x1000, 0),
    (0x1001, 0),
    (0x1017, 0),
    (0x1018, 4),
    (0x2000, 0),
    (0x2001, 0),
    (0x2004, 0),
    (0x2006, 0),
    (0x1A00, 1),
];

/// The hostile node as a world device (see the module documentation).
pub struct HostileNode {
    port: SimCanPort,
    cfg: HostileConfig,
    rng: SimRng,
    next: Option<Instant>,
    counts: Rc<Cell<HostileCounts>>,
}

impl HostileNode {
    /// A hostile node on `port`; the counts are shared with the returned handle.
    pub fn new(port: SimCanPort, cfg: HostileConfig) -> (HostileNode, Rc<Cell<HostileCounts>>) {
        let counts = Rc::new(Cell::new(HostileCounts::default()));
        let mut rng = SimRng::new(cfg.seed);
        let rng = rng.fork(0x4057);
        (
            HostileNode {
                port,
                cfg,
                rng,
                next: None,
                counts: counts.clone(),
            },
            counts,
        )
    }

    fn gap(&mut self) -> Duration {
        // Exponential with mean 1/rate, at least 1 µs, at most 10 s.
        let u = self.rng.next_f64().max(1e-12);
        let s = (-u.ln() / self.cfg.rate_hz).min(10.0);
        Duration::from_micros(((s * 1e6) as u64).max(1))
    }

    fn node(&mut self) -> u16 {
        1 + self.rng.below(u64::from(self.cfg.nodes.max(1))) as u16
    }

    fn random_bytes(&mut self, d: &mut [u8]) {
        for b in d {
            *b = self.rng.next_u64() as u8;
        }
    }

    /// One forged frame of a seeded kind; `None` if every weight is zero.
    pub fn forge(&mut self) -> Option<(usize, CanFrame)> {
        let total: u64 = self.cfg.weights.iter().map(|&w| u64::from(w)).sum();
        if total == 0 {
            return None;
        }
        let mut pick = self.rng.below(total);
        let mut kind = 0;
        for (i, &w) in self.cfg.weights.iter().enumerate() {
            if pick < u64::from(w) {
                kind = i;
                break;
            }
            pick -= u64::from(w);
        }
        let mut d = [0u8; 8];
        self.random_bytes(&mut d);
        let (id, len) = match kind {
            0 => {
                // SDO request: upload initiate, expedited download, block upload initiate,
                // abort, or a random command byte, to a real object.
                let (index, sub) = OBJECTS[self.rng.below(OBJECTS.len() as u64) as usize];
                d[0] = match self.rng.below(5) {
                    0 => 0x40,
                    1 => 0x2F | (self.rng.below(4) as u8) << 2,
                    2 => 0xA4,
                    3 => 0x80,
                    _ => d[0],
                };
                d[1..3].copy_from_slice(&index.to_le_bytes());
                d[3] = sub;
                (0x600 + self.node(), 8)
            }
            1 => {
                // Forged server answer: upload/download responses, segments, block frames,
                // aborts, or random.
                d[0] = match self.rng.below(6) {
                    0 => 0x60,
                    1 => 0x43,
                    2 => 0x41,
                    3 => 0xC4,
                    4 => 0x80,
                    _ => d[0],
                };
                (0x580 + self.node(), 8)
            }
            2 => {
                // LSS request: switch state global/selective, configure node-ID, inquire, Fastscan.
                d[0] = match self.rng.below(6) {
                    0 => 0x04,
                    1 => 0x11,
                    2 => 0x40 + self.rng.below(4) as u8,
                    3 => 0x5A + self.rng.below(5) as u8,
                    4 => 0x51,
                    _ => d[0],
                };
                (0x7E5, 8)
            }
            3 => {
                // Forged LSS answers: identify slave, configure confirmations, inquire answers.
                d[0] = match self.rng.below(5) {
                    0 => 0x4F,
                    1 => 0x11,
                    2 => 0x44,
                    3 => 0x5A + self.rng.below(5) as u8,
                    _ => d[0],
                };
                (0x7E4, 8)
            }
            5 => {
                d[0] = [0x60, 0x41, 0x43, 0x4F][self.rng.below(4) as usize];
                (0x580 + self.node(), 8)
            }
            _ => {
                d[0] = [0x01, 0x02, 0x80, 0x81, 0x82][self.rng.below(5) as usize];
                d[1] = if self.rng.chance(0.2) {
                    0
                } else {
                    self.node() as u8
                };
                (0x000, 2)
            }
        };
        CanFrame::new_standard(id, &d[..len]).map(|f| (kind, f))
    }
}

impl Device for HostileNode {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        while self.port.receive().is_ok() {}
        if self.cfg.rate_hz <= 0.0 || now >= self.cfg.stop {
            return None;
        }
        let next = match self.next {
            Some(t) => t,
            None => {
                let t = self.cfg.start.max(now) + self.gap();
                self.next = Some(t);
                t
            }
        };
        if now < next {
            return Some(next);
        }
        if let Some((kind, f)) = self.forge() {
            let mut c = self.counts.get();
            match self.port.transmit(&f) {
                Ok(_) => c.sent[kind] += 1,
                Err(_) => c.blocked += 1,
            }
            self.counts.set(c);
        }
        let t = now + self.gap();
        self.next = Some(t);
        (t < self.cfg.stop).then_some(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::{BusConfig, NodeConfig};
    use crate::world::World;

    fn run(seed: u64) -> (HostileCounts, Vec<(u64, u32, Vec<u8>)>) {
        let mut w = World::new(1, BusConfig::default());
        let port = w.attach_port(NodeConfig::named("hostile"));
        let node = port.node();
        let _listener = w.attach_port(NodeConfig::named("listener"));
        w.bus().borrow_mut().enable_trace();
        let cfg = HostileConfig {
            seed,
            rate_hz: 2000.0,
            weights: [1, 1, 1, 1, 1, 1],
            nodes: 9,
            start: Instant::from_millis(10),
            stop: Instant::from_millis(510),
        };
        let (dev, counts) = HostileNode::new(port, cfg);
        w.add_device(Box::new(dev), Some(node));
        w.run_until(Instant::from_millis(600));
        let trace = w
            .bus()
            .borrow_mut()
            .take_trace()
            .into_iter()
            .map(|t| {
                (
                    t.time.as_micros(),
                    t.frame.raw_id(),
                    t.frame.payload().to_vec(),
                )
            })
            .collect();
        (counts.get(), trace)
    }

    #[test]
    fn injects_every_kind_at_about_the_rate_within_its_window_reproducibly() {
        let (c, trace) = run(7);
        // 2000/s over 0.5 s: about 1000 frames.
        assert!((800..=1200).contains(&c.total()), "{c:?}");
        assert!(c.sent.iter().all(|&n| n > 80), "every kind: {c:?}");
        assert_eq!(trace.len() as u64, c.total());
        assert!(trace.iter().all(|(t, _, _)| (10_000..=511_000).contains(t)));
        for (_, id, data) in &trace {
            let ok = matches!(id, 0x601..=0x609 | 0x581..=0x589 | 0x7E4 | 0x7E5 | 0x000);
            assert!(ok, "unexpected id {id:#x}");
            if (0x601..=0x609).contains(id) {
                let index = u16::from_le_bytes([data[1], data[2]]);
                assert!(
                    !(0x6040..=0x60FF).contains(&index) && index != 0x2003 && index != 0x1010,
                    "never a drive, unlock or save object: {index:#x}"
                );
            }
        }
        assert_eq!(
            run(7),
            (c, trace),
            "same seed, same frames at the same times"
        );
        assert_ne!(run(8).1, run(7).1);
    }
}
