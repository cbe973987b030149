//! Whether the arm's bus cycle is progressing — what `WATCHDOG=1` vouches for: the bus process
//! is alive, not stopped, and its cycle advances (the `cycles` counter of the status it
//! publishes every 100 ms of cycles, `modrob_rt::payload::ArmStatus`). While the arm is being
//! (re-)commissioned no status comes; then the process must be alive and not stopped (the
//! commissioning's own bounds end a stuck one), for at most [`COMMISSION_GRACE`].
//!
//! The supervisor reads the status through an iceoryx2 subscriber of its own (buffer 1, safe
//! overflow): however late it reads, it never holds up a cycle.

use std::time::{Duration, Instant};

use modrob_rt::services::StatusObserver;

/// Longest (re-)commissioning the watchdog covers without a cycle: well past the commissioning
/// bounds (phases of a few seconds, up to 20 attempts 0.5 s apart while an arm is re-plugged).
pub const COMMISSION_GRACE: Duration = Duration::from_secs(120);

/// Shortest stall that withholds the watchdog: three status periods (the status comes every
/// 100 ms of cycles), so scheduling noise on a loaded machine does not count.
pub const MIN_STALL: Duration = Duration::from_millis(300);

/// The verdict of one check.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Ping.
    Healthy,
    /// Do not ping, and why (for the log).
    Stuck(String),
}

/// Follows the bus cycle of one arm.
pub struct CycleProgress {
    status: StatusObserver,
    /// The status's cycle counter last seen and when it changed.
    last_cycles: Option<u64>,
    last_advance: Instant,
    /// A cycle is expected (commissioned), else (re-)commissioning since `phase_since`.
    cycling: bool,
    phase_since: Instant,
    /// A stall longer than this withholds the watchdog.
    stall: Duration,
}

impl CycleProgress {
    /// Subscribes to `arm`'s status; a stall longer than `stall`, [`MIN_STALL`] and three
    /// status periods at `rate_hz` (the status comes every `max(1, rate/10)` cycles) withholds
    /// the watchdog.
    pub fn open(arm: &str, stall: Duration, rate_hz: u32) -> anyhow::Result<CycleProgress> {
        let status = StatusObserver::open(&format!("modrob-serve-{arm}"), arm)?;
        let now = Instant::now();
        Ok(CycleProgress {
            status,
            last_cycles: None,
            last_advance: now,
            cycling: false,
            phase_since: now,
            stall: stall
                .max(MIN_STALL)
                .max(Duration::from_secs(3) / rate_hz.clamp(1, 10)),
        })
    }

    /// The arm is being (re-)commissioned from `now` on (a bus process started, or it printed
    /// `re-commissioning`).
    pub fn commissioning(&mut self, now: Instant) {
        self.cycling = false;
        self.phase_since = now;
    }

    /// The arm was commissioned at `now`: its cycle starts (a new run counts from 0).
    pub fn commissioned(&mut self, now: Instant) {
        self.cycling = true;
        self.phase_since = now;
        self.last_advance = now;
        self.last_cycles = None;
    }

    /// Takes the statuses that came; checks the bus process `pid`.
    pub fn check(&mut self, now: Instant, pid: u32) -> Verdict {
        while let Some(s) = self.status.receive() {
            let c = s.cycles;
            if self.last_cycles != Some(c) {
                self.last_cycles = Some(c);
                self.last_advance = now;
            }
        }
        if self.cycling {
            let quiet = now.saturating_duration_since(self.last_advance);
            if quiet > self.stall {
                return Verdict::Stuck(format!(
                    "the bus cycle has not advanced for {} ms (last cycle {}; bus process pid {pid}{})",
                    quiet.as_millis(),
                    self.last_cycles
                        .map_or_else(|| "none".to_string(), |c| c.to_string()),
                    match process_state(pid) {
                        Some(st) => format!(", state {st}"),
                        None => String::new(),
                    }
                ));
            }
            return Verdict::Healthy;
        }
        if let Some(st @ ('T' | 't')) = process_state(pid) {
            return Verdict::Stuck(format!(
                "the bus process pid {pid} is stopped (state {st}) while commissioning"
            ));
        }
        let took = now.saturating_duration_since(self.phase_since);
        if took > COMMISSION_GRACE {
            return Verdict::Stuck(format!(
                "commissioning has taken {} s (more than {} s)",
                took.as_secs(),
                COMMISSION_GRACE.as_secs()
            ));
        }
        Verdict::Healthy
    }
}

/// The state letter of process `pid` (`/proc/PID/stat`, field 3: R, S, D, T stopped, t traced,
/// Z zombie…), `None` when it cannot be read.
pub fn process_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // `pid (comm) S …`: comm may contain spaces and parentheses; the state follows the last ')'.
    let (_, rest) = stat.rsplit_once(')')?;
    rest.trim_start().chars().next()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stopped_process_reads_as_stopped() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = child.id();
        assert!(matches!(process_state(pid), Some('R' | 'S')));
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
        let end = Instant::now() + Duration::from_secs(5);
        while process_state(pid) != Some('T') && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(process_state(pid), Some('T'));
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(process_state(u32::MAX), None);
    }
}
