//! A counting global allocator for the "allocates nothing" tests (one copy, included with
//! `#[path = "support/counting_alloc.rs"] mod counting_alloc;` by each test binary that needs it).
//!
//! Only allocations made by the thread that armed the counter are counted: the test harness
//! allocates on its own threads meanwhile.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if ARMED.with(|a| a.get()) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Counting on this thread, from [`Counter::start`] to [`Counter::stop`].
pub struct Counter {
    before: usize,
}

impl Counter {
    /// Arms the counter for this thread.
    pub fn start() -> Counter {
        let before = ALLOCS.load(Ordering::Relaxed);
        ARMED.with(|a| a.set(true));
        Counter { before }
    }

    /// Disarms it and returns the allocations (and reallocations) made since `start`.
    pub fn stop(self) -> usize {
        ARMED.with(|a| a.set(false));
        ALLOCS.load(Ordering::Relaxed) - self.before
    }
}

/// Allocations made by `f` on this thread, and its result.
#[allow(dead_code)]
pub fn count<R>(f: impl FnOnce() -> R) -> (usize, R) {
    let c = Counter::start();
    let r = f();
    (c.stop(), r)
}
