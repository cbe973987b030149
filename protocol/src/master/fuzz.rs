//! The body of the `master` fuzz target (`fuzz/fuzz_targets/master.rs`), here so that it also
//! runs as a property test where cargo-fuzz is not available (`protocol/tests/master_fuzz.rs`).
//!
//! Input: a sequence of ops `[op, …]` fed to a [`Master`] commissioning from t = 0; by `op % 5`:
//! 0. time passes: `[dt]` × 10 µs, then `handle_timeout`;
//! 1. an LSS answer on 0x7E4: `[b]`, b even: the confirmation of *configure node-ID*, else 8
//!    more bytes;
//! 2. an SDO response on 0x580 + n, n in 1..=9: `[n, b0..b7]`;
//! 3. an SDO serial answer for node n: `[n, s0..s3]` (expedited 0x1018:4, so that uploads start);
//! 4. any standard frame: `[id_lo, id_hi, len, b…]`.
//!
//! Then the bus falls silent and time jumps from deadline to deadline.
//! Asserts: no panic; every frame sent is NMT (0x000, 2 bytes), LSS (0x7E5, 0 or 8 bytes) or SDO
//! (0x601..=0x609, 8 bytes); at most one final event, after which the master is idle; while busy
//! there is always a deadline; once silent the run ends by its total bound; a `Commissioned`
//! names as many nodes as have a valid record.

use super::{Config, Event, Master};
use crate::cob::NodeId;
use crate::record;
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;

const NODES: usize = 9;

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

struct Check {
    finals: u32,
}

fn drain(m: &mut Master<NODES>, now: Instant, c: &mut Check) {
    while let Some(f) = m.poll_transmit(now) {
        let id = f.cob_id();
        let len = f.payload().len();
        let ok = match id {
            Some(0x000) => len == 2,
            Some(0x7E5) => len == 0 || len == 8,
            Some(0x601..=0x609) => len == 8,
            _ => false,
        };
        assert!(ok, "unexpected frame {f:?}");
    }
    while let Some(e) = m.poll_event() {
        match e {
            Event::Commissioned { count } => {
                c.finals += 1;
                for k in 1..=count {
                    let node = NodeId::new(k).expect("count ≤ 127");
                    let rec = m.record(node).expect("a commissioned node has its record");
                    assert!(record::decode(rec).is_ok());
                }
            }
            Event::Failed(_) => c.finals += 1,
            Event::Configured { .. } => panic!("configured without being asked"),
            Event::Assigned { .. }
            | Event::Record { .. }
            | Event::Retrying { .. }
            | Event::FellBack { .. }
            | Event::StaleRound { .. } => {}
        }
        assert!(c.finals <= 1, "a second final event");
    }
    if c.finals == 1 {
        assert!(!m.is_busy());
    }
    if m.is_busy() {
        assert!(m.poll_timeout().is_some(), "busy without a deadline");
    }
}

/// Runs one input (see the module docs); panics on a violated assertion.
pub fn drive(data: &[u8]) {
    let mut input = Input(data);
    let cfg = Config {
        lss_timeout: Duration::from_millis(2),
        lss_quiet: Duration::from_micros(500),
        total_timeout: Duration::from_secs(2),
        ..Config::default()
    };
    let mut m = Master::<NODES>::new();
    let mut now = Instant::ZERO;
    let mut c = Check { finals: 0 };
    m.commission(now, cfg);
    drain(&mut m, now, &mut c);
    while let Some(op) = input.byte() {
        let frame = match op % 5 {
            0 => {
                now += Duration::from_micros(10 * u64::from(input.byte().unwrap_or(0)));
                m.handle_timeout(now);
                None
            }
            1 => {
                if input.byte().unwrap_or(0) % 2 == 0 {
                    CanFrame::new_standard(0x7E4, &[0x11, 0, 0, 0, 0, 0, 0, 0])
                } else {
                    CanFrame::new_standard(0x7E4, &input.bytes::<8>())
                }
            }
            2 => {
                let n = u16::from(input.byte().unwrap_or(0)) % 9 + 1;
                CanFrame::new_standard(0x580 + n, &input.bytes::<8>())
            }
            3 => {
                let n = u16::from(input.byte().unwrap_or(0)) % 9 + 1;
                let s = input.bytes::<4>();
                CanFrame::new_standard(0x580 + n, &[0x43, 0x18, 0x10, 0x04, s[0], s[1], s[2], s[3]])
            }
            _ => {
                let [lo, hi, len] = input.bytes::<3>();
                let id = u16::from_le_bytes([lo, hi]) & 0x7FF;
                let len = usize::from(len % 9);
                let b = input.bytes::<8>();
                CanFrame::new_standard(id, &b[..len])
            }
        };
        if let Some(f) = frame {
            m.handle_frame(now, &f);
        }
        drain(&mut m, now, &mut c);
    }
    // Silence: jump from deadline to deadline; the total bound ends it (or the input's own time
    // steps went past it already).
    let bound = (Instant::ZERO + cfg.total_timeout).max(now);
    let mut steps = 0u32;
    while m.is_busy() {
        let t = m.poll_timeout().expect("busy without a deadline");
        now = now.max(t);
        m.handle_timeout(now);
        drain(&mut m, now, &mut c);
        steps += 1;
        assert!(steps < 100_000, "no progress");
    }
    assert!(
        now <= bound,
        "ended at {now:?}, after the total bound {bound:?}"
    );
    assert_eq!(c.finals, 1, "the run ended without a final event");
}
