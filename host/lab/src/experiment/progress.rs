//! [`Progress`]: how much simulated time the runs of a command have covered, for a progress bar
//! drawn by another thread (the CLI's, on a terminal). The runs only add to an atomic counter —
//! no allocation, no formatting, no lock in their loops.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Simulated time covered so far, shared between the runs and whoever displays it; clones share
/// the counter. Several runs in a row (a figure) add to the same counter.
#[derive(Clone, Debug, Default)]
pub struct Progress(Arc<AtomicU64>);

impl Progress {
    /// A counter at 0 s.
    pub fn new() -> Progress {
        Progress::default()
    }

    /// Adds `dt_ns` nanoseconds of simulated time.
    pub fn add_ns(&self, dt_ns: u64) {
        self.0.fetch_add(dt_ns, Ordering::Relaxed);
    }

    /// Simulated time covered, s.
    pub fn done_s(&self) -> f64 {
        self.0.load(Ordering::Relaxed) as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::Progress;

    #[test]
    fn clones_share_the_counter() {
        let p = Progress::new();
        let q = p.clone();
        q.add_ns(1_500_000_000);
        p.add_ns(500_000_000);
        assert_eq!(p.done_s(), 2.0);
    }
}
