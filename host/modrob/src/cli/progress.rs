//! Progress bars on stderr (indicatif) for work over ~2 s — `experiment` (a run, a figure, the
//! full stack), `demo`, `bench control`, `control --in-process` — drawn **only when stderr is a terminal** and `-q` is not
//! given: piped or redirected, stderr gets no progress bytes at all.
//!
//! The work adds simulated time to a [`Progress`] counter (an atomic: nothing else in its loop);
//! a thread of this module reads it every [`TICK`] and redraws the bar.

use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use modrob_lab::experiment::Progress;

/// How often the bar is redrawn.
pub const TICK: Duration = Duration::from_millis(100);

static QUIET: AtomicBool = AtomicBool::new(false);

/// `-q`: no progress bars.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// A bar shown while the work runs; cleared from the terminal when dropped.
pub struct Bar {
    counter: Progress,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// A bar of `total_s` simulated seconds labelled `what`, or `None` when stderr is not a
/// terminal or `-q` was given (then nothing is drawn and nothing counts).
pub fn start(what: &str, total_s: f64) -> Option<Bar> {
    if QUIET.load(Ordering::Relaxed) || !std::io::stderr().is_terminal() {
        return None;
    }
    let counter = Progress::new();
    let stop = Arc::new(AtomicBool::new(false));
    let total_ms = (total_s * 1e3).round().max(1.0) as u64;
    let bar = ProgressBar::with_draw_target(Some(total_ms), ProgressDrawTarget::stderr());
    let style = ProgressStyle::with_template(
        "{msg} [{wide_bar}] {percent:>3}% of simulated time, eta {eta}",
    )
    .map(|s| s.progress_chars("=> "))
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_message(what.to_string());
    let thread = {
        let (counter, stop) = (counter.clone(), stop.clone());
        std::thread::Builder::new()
            .name("progress".into())
            .spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    bar.set_position(((counter.done_s() * 1e3) as u64).min(total_ms));
                    std::thread::sleep(TICK);
                }
                bar.finish_and_clear();
            })
            .ok()
    };
    Some(Bar {
        counter,
        stop,
        thread,
    })
}

impl Bar {
    /// The counter the work adds its simulated time to.
    pub fn counter(&self) -> Progress {
        self.counter.clone()
    }
}

impl Drop for Bar {
    /// Stops the drawing thread (it checks every [`TICK`], so the join is bounded) and clears
    /// the bar.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
