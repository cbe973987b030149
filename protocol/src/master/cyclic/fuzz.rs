//! The body of the `cyclic_master` fuzz target (`fuzz/fuzz_targets/cyclic_master.rs`), here so
//! that it also runs as a property test where cargo-fuzz is not available
//! (`protocol/tests/cyclic_master_fuzz.rs`).
//!
//! A [`Cyclic`] with three joints (nodes 1, 2, 4) configures from t = 0; input ops by `op % 8`:
//! 0. time passes: `[dt]` × 50 µs, then `handle_timeout`;
//! 1. an SDO response of joint `k`: `[k, b0..b7]`;
//! 2. a TPDO of node `k % 8`: `[k, len, b…]`;
//! 3. a heartbeat: `[k, state]`;
//! 4. an EMCY: `[k, b0..b7]`;
//! 5. any standard frame: `[id_lo, id_hi, len, b…]`;
//! 6. a command `[c, t0, t1, t2]`: cycle on the grid / caller-paced (torques `t·10` N·m, 0xFF =
//!    NaN), quick stop, enable, stop;
//! 7. toggle "helpful slaves": every expedited SDO request is then answered as a healthy module
//!    would (so that configuration gets through and the running states are reached).
//!
//! Then the bus falls silent and time jumps from deadline to deadline.
//! Asserts: no panic; every frame sent is NMT (2 bytes), SYNC (0 bytes), the torque group RPDO
//! 0x201 (6 bytes), SDO to a joint (8 bytes) or the host heartbeat 0x77F (1 byte); while a
//! command or a cycle runs there is always a deadline; at most one `Done` per command; a fresh
//! reading is always the first TPDO of *that* joint's node in the cycle's window (never another
//! joint's value); once silent everything ends within its bounds.

use super::{Action, Config, Cyclic, Event, JointSpec, Pace, TpdoLayout};
use crate::cob::NodeId;
use crate::record::JointType;
use crate::sdo::client::ClientConfig;
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;

const NODES: [u8; 3] = [1, 2, 4];

struct Input<'a>(&'a [u8]);

impl Input<'_> {
    fn byte(&mut self) -> Option<u8> {
        let (b, rest) = self.0.split_first()?;
        self.0 = rest;
        Some(*b)
    }
    fn bytes<const K: usize>(&mut self) -> [u8; K] {
        let mut b = [0u8; K];
        for x in &mut b {
            *x = self.byte().unwrap_or(0);
        }
        b
    }
}

fn config() -> Config {
    Config {
        period: Duration::from_millis(1),
        bitrate: 1_000_000,
        layout: TpdoLayout::PositionOnly,
        host: NodeId::new(0x7F).unwrap_or(NodeId::new(1).unwrap_or_else(|| unreachable!())),
        host_heartbeat: Duration::from_millis(10),
        consumer_ms: 50,
        max_consecutive_misses: 3,
        sdo: ClientConfig {
            timeout: Duration::from_millis(5),
            retries: 1,
            blksize: 127,
            crc: true,
        },
        configure_bound: Duration::from_millis(300),
        enable_bound: Duration::from_millis(300),
        stop_bound: Duration::from_millis(100),
    }
}

struct Harness {
    m: Cyclic<4>,
    now: Instant,
    helpful: bool,
    /// Commands started, `Done` events seen.
    commands: u32,
    dones: u32,
    /// A cycle's window is open (its SYNC went out).
    window: bool,
    /// First TPDO counts of each joint in the open window.
    first: [Option<i32>; 3],
}

impl Harness {
    fn joint_of(node: u16) -> Option<usize> {
        NODES.iter().position(|&k| u16::from(k) == node)
    }

    fn answer(f: &CanFrame) -> Option<CanFrame> {
        let id = f.cob_id()?;
        let node = Self::joint_of(id.checked_sub(0x600)?)?;
        let p = f.payload();
        let mut b = [0u8; 8];
        b[1..4].copy_from_slice(p.get(1..4)?);
        let (index, sub) = (u16::from_le_bytes([p[1], p[2]]), p[3]);
        match p[0] {
            0x40 => {
                let v: u32 = match (index, sub) {
                    (0x1018, 4) => 1000 + node as u32,
                    (0x2006, 0) => 4096,
                    (0x6041, 0) => 0x27,
                    _ => 0,
                };
                b[0] = if index == 0x6041 { 0x4B } else { 0x43 };
                b[4..].copy_from_slice(&v.to_le_bytes());
            }
            0x2F | 0x2B | 0x23 => b[0] = 0x60,
            _ => return None,
        }
        CanFrame::new_standard(0x580 + u16::from(NODES[node]), &b)
    }

    fn drain(&mut self) {
        loop {
            let mut any = false;
            while let Some(f) = self.m.poll_transmit() {
                any = true;
                let id = f.cob_id();
                let len = f.payload().len();
                let ok = match id {
                    Some(0x000) => len == 2,
                    Some(0x080) => len == 0,
                    Some(0x201) => len == 6,
                    Some(0x601 | 0x602 | 0x604) => len == 8,
                    Some(0x77F) => len == 1,
                    _ => false,
                };
                assert!(ok, "unexpected frame {f:?}");
                if id == Some(0x080) && self.m.cycle_open() {
                    self.window = true;
                    self.first = [None; 3];
                }
                if self.helpful
                    && let Some(r) = Self::answer(&f)
                {
                    self.m.handle_frame(self.now, &r);
                }
            }
            while let Some(e) = self.m.poll_event() {
                any = true;
                match e {
                    Event::Done { .. } => {
                        self.dones += 1;
                        assert!(self.dones <= self.commands, "Done without a command");
                    }
                    Event::Sampled { .. } => {
                        for j in 0..3 {
                            let r = self.m.reading(j);
                            if r.fresh {
                                assert!(self.window, "fresh reading without a window");
                                assert_eq!(Some(r.counts), self.first[j], "joint {j}");
                            }
                        }
                        self.window = false;
                    }
                    _ => {}
                }
            }
            if !any {
                break;
            }
        }
        if self.m.is_busy() || self.m.cycle_open() {
            assert!(
                self.m.poll_timeout().is_some(),
                "running without a deadline"
            );
        }
    }

    fn frame(&mut self, f: &CanFrame) {
        if let Some(id) = f.cob_id()
            && (0x181..=0x1FF).contains(&id)
            && let Some(j) = Self::joint_of(id - 0x180)
            && self.window
            && self.first[j].is_none()
            && f.payload().len() >= 4
        {
            let p = f.payload();
            self.first[j] = Some(i32::from_le_bytes([p[0], p[1], p[2], p[3]]));
        }
        self.m.handle_frame(self.now, f);
    }
}

fn std_frame(id: u16, data: &[u8]) -> Option<CanFrame> {
    CanFrame::new_standard(id & 0x7FF, &data[..data.len().min(8)])
}

/// Runs one fuzz input (see the module docs).
pub fn drive(data: &[u8]) {
    let joints: [JointSpec; 3] = core::array::from_fn(|j| JointSpec {
        node: NodeId::new(NODES[j]).unwrap_or_else(|| unreachable!()),
        serial: 1000 + j as u32,
        joint_type: JointType::Revolute,
        rated_torque: 100.0,
        torque_limit: 50.0,
    });
    let Ok(m) = Cyclic::<4>::new(&joints, config()) else {
        unreachable!("three distinct joints fit")
    };
    let mut h = Harness {
        m,
        now: Instant::ZERO,
        helpful: false,
        commands: 1,
        dones: 0,
        window: false,
        first: [None; 3],
    };
    h.m.configure(h.now);
    h.drain();
    let mut input = Input(data);
    let mut ops = 0;
    while let Some(op) = input.byte() {
        ops += 1;
        if ops > 2000 {
            break;
        }
        match op % 8 {
            0 => {
                let dt = input.byte().unwrap_or(0);
                h.now += Duration::from_micros(50 * u64::from(dt));
                h.m.handle_timeout(h.now);
            }
            1 => {
                let [k, b @ ..]: [u8; 9] = input.bytes();
                if let Some(f) = std_frame(0x580 + u16::from(NODES[usize::from(k % 3)]), &b) {
                    h.frame(&f);
                }
            }
            2 => {
                let [k, len] = input.bytes();
                let b: [u8; 8] = input.bytes();
                let node = u16::from(k % 8);
                if let Some(f) = std_frame(0x180 + node, &b[..usize::from(len % 9)]) {
                    h.frame(&f);
                }
            }
            3 => {
                let [k, state] = input.bytes();
                if let Some(f) = std_frame(0x700 + u16::from(k % 8), &[state]) {
                    h.frame(&f);
                }
            }
            4 => {
                let [k, b @ ..]: [u8; 9] = input.bytes();
                if let Some(f) = std_frame(0x080 + u16::from(k % 8), &b) {
                    h.frame(&f);
                }
            }
            5 => {
                let [lo, hi, len] = input.bytes();
                let b: [u8; 8] = input.bytes();
                if let Some(f) = std_frame(u16::from_le_bytes([lo, hi]), &b[..usize::from(len % 9)])
                {
                    h.frame(&f);
                }
            }
            6 => {
                let [c, t @ ..]: [u8; 4] = input.bytes();
                let tau: [f64; 3] = core::array::from_fn(|j| {
                    if t[j] == 0xFF {
                        f64::NAN
                    } else {
                        f64::from(t[j] as i8) * 10.0
                    }
                });
                let was_busy = h.m.is_busy();
                let ready = h.m.is_ready();
                match c % 5 {
                    0 => {
                        let _ = h.m.cycle(h.now, &tau, Pace::Grid);
                    }
                    1 => {
                        let collect = Duration::from_micros(100 * u64::from(t[0]));
                        let _ = h.m.cycle(h.now, &tau, Pace::Now { collect });
                    }
                    2 => h.m.quick_stop(h.now),
                    3 => h.m.enable(h.now),
                    _ => h.m.stop(h.now),
                }
                if c % 5 >= 2 && ready && !was_busy {
                    h.commands += 1;
                }
            }
            _ => h.helpful = !h.helpful,
        }
        h.drain();
    }
    // Silence: deadline to deadline. Every command and cycle ends within its bounds.
    let start = h.now;
    let limit = config().configure_bound + config().stop_bound + Duration::from_millis(50);
    let mut steps = 0;
    while h.m.is_busy() || h.m.cycle_open() {
        let Some(t) = h.m.poll_timeout() else {
            unreachable!("asserted in drain")
        };
        h.now = h.now.max(t);
        h.m.handle_timeout(h.now);
        h.drain();
        steps += 1;
        assert!(steps < 100_000, "no progress");
        assert!(
            h.now - start <= limit,
            "still running after {:?}",
            h.now - start
        );
    }
    let _ = Action::Configure;
}
