//! `CyclicMaster::cycle` and `cycle_now` (with the heartbeat watch) allocate nothing: the master is configured on the simulated assembly,
//! then cycled against a scripted bus (answers SYNC with one TPDO per joint from a fixed array,
//! no allocation of its own) while a counting global allocator watches.

#![allow(clippy::needless_range_loop)]

mod sim_common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use modrob_canopen::bus::{BusError, CanBus};
use modrob_canopen::commission::{CommissionOptions, commission};
use modrob_canopen::cyclic::{CyclicOptions, configure};
use modrob_lab::sim_bus::SimBus;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim_common::*;

struct Counting;
static COUNT: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNT.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNT.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

/// Answers each SYNC with a TPDO (8 bytes) from every node in `nodes`, 100 µs apart.
struct Scripted {
    now: Instant,
    nodes: [u8; 8],
    n: usize,
    queue: [(Instant, CanFrame); 8],
    head: usize,
    len: usize,
    tick: i32,
}

impl CanBus for Scripted {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        if f.cob_id() == Some(0x080) {
            self.tick += 1;
            for k in 0..self.n {
                let mut b = [0u8; 8];
                b[..4].copy_from_slice(&(self.tick * 1000 + k as i32).to_le_bytes());
                let f = CanFrame::new_standard(0x180 + u16::from(self.nodes[k]), &b).unwrap();
                self.queue[k] = (self.now + Duration::from_micros(100 * (k as u64 + 1)), f);
            }
            self.head = 0;
            self.len = self.n;
        }
        Ok(())
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        if self.head < self.len && self.queue[self.head].0 <= deadline {
            let (t, f) = self.queue[self.head];
            self.head += 1;
            self.now = self.now.max(t);
            return Ok(Some(f));
        }
        self.now = self.now.max(deadline);
        Ok(None)
    }
    fn now(&self) -> Instant {
        self.now
    }
}

#[test]
fn a_control_period_allocates_nothing() {
    let records = lwa4p("I");
    let mut asm = SimBus(SimAssembly::new(&records, AssemblyOptions::default()).unwrap());
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    let mut m = configure(&mut asm, &c, &CyclicOptions::virtual_time(500.0)).unwrap();
    let mut nodes = [0u8; 8];
    let n = m.dof();
    for (k, node) in m.joint_nodes().enumerate() {
        nodes[k] = node;
    }
    let mut bus = Scripted {
        now: asm.now(),
        nodes,
        n,
        queue: [(Instant::ZERO, CanFrame::new_standard(0, &[]).unwrap()); 8],
        head: 0,
        len: 0,
        tick: 0,
    };
    let mut s = m.sample_buffer();
    let tau = vec![1.0; n];
    COUNT.store(true, Ordering::SeqCst);
    for _ in 0..200 {
        m.cycle(&mut bus, &tau, &mut s).unwrap();
    }
    COUNT.store(false, Ordering::SeqCst);
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst),
        0,
        "allocations in 200 cycles"
    );
    // The scripted TPDOs were decoded (tick 200: counts 200 000 + k).
    for k in 0..n {
        assert_eq!(s.counts[k], 200_000 + k as i32);
        assert!(!s.stale[k]);
    }
    assert_eq!(m.stats().cycles, 200);
    assert_eq!(m.stats().missed_tpdos, 0);

    // Caller-paced cycles with the heartbeat watch on (the real-time bus process's path): the
    // caller's sleep to its next deadline is a `recv` until then.
    let watched: Vec<(u8, u32)> = c.modules.iter().map(|x| (x.node_id, x.serial)).collect();
    m.watch_heartbeats(&watched, Duration::from_secs(10), bus.now());
    let period = Duration::from_millis(2);
    COUNT.store(true, Ordering::SeqCst);
    for _ in 0..200 {
        let next = bus.now() + period;
        m.cycle_now(&mut bus, &tau, &mut s, Duration::from_micros(1500))
            .unwrap();
        while bus.recv(next).unwrap().is_some() {}
    }
    COUNT.store(false, Ordering::SeqCst);
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst),
        0,
        "allocations in 200 caller-paced cycles"
    );
    for k in 0..n {
        assert_eq!(s.counts[k], 400_000 + k as i32);
        assert!(!s.stale[k]);
    }
    assert_eq!(m.stats().missed_tpdos, 0);
}
