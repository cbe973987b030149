//! The shared monotonic clock and absolute-deadline pacing.
//!
//! iceoryx2's WaitSet timeouts round up to whole milliseconds and drift
//! (`ecosystem-notes.md` §1.4), so the loops pace themselves: the next cycle's start is an
//! absolute `CLOCK_MONOTONIC` deadline (`clock_nanosleep(TIMER_ABSTIME)`), advanced by exactly
//! one period per cycle. Both processes read the same clock, so time stamps in the payloads
//! compare across processes on one machine.

/// `CLOCK_MONOTONIC` now, ns.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// How to wait for an absolute deadline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    /// Sleep in the kernel until the deadline (`clock_nanosleep(TIMER_ABSTIME)`).
    Sleep,
    /// Spin on the clock until the deadline (one core at 100 %; lowest wake-up latency).
    BusyWait,
}

/// Waits until `CLOCK_MONOTONIC` reaches `deadline_ns`; returns at once if it has passed.
pub fn wait_until(deadline_ns: u64, pacing: Pacing) {
    match pacing {
        Pacing::BusyWait => {
            while now_ns() < deadline_ns {
                core::hint::spin_loop();
            }
        }
        Pacing::Sleep => {
            let ts = libc::timespec {
                tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
                tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
            };
            loop {
                // SAFETY: `ts` is a valid timespec, the remainder pointer may be null for
                // TIMER_ABSTIME.
                let rc = unsafe {
                    libc::clock_nanosleep(
                        libc::CLOCK_MONOTONIC,
                        libc::TIMER_ABSTIME,
                        &ts,
                        core::ptr::null_mut(),
                    )
                };
                // EINTR: a signal arrived; sleep again towards the same absolute deadline.
                if rc != libc::EINTR {
                    break;
                }
            }
        }
    }
}

/// CPU time (user + system) of this process and of its waited-for children, ns.
pub fn cpu_time_ns() -> (u64, u64) {
    let get = |who| {
        // SAFETY: an all-zero rusage is a valid value for getrusage to overwrite.
        let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
        // SAFETY: `ru` is a valid, writable rusage.
        unsafe { libc::getrusage(who, &mut ru) };
        let tv = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1000;
        tv(ru.ru_utime) + tv(ru.ru_stime)
    };
    (get(libc::RUSAGE_SELF), get(libc::RUSAGE_CHILDREN))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wait_until_reaches_the_deadline() {
        for pacing in [Pacing::Sleep, Pacing::BusyWait] {
            let start = now_ns();
            let deadline = start + 2_000_000;
            wait_until(deadline, pacing);
            assert!(now_ns() >= deadline, "{pacing:?} returned early");
        }
    }

    #[test]
    fn past_deadline_returns() {
        let start = now_ns();
        wait_until(start.saturating_sub(1_000_000), Pacing::Sleep);
        // Not a timing assertion: only that a past deadline does not sleep a full second.
        assert!(now_ns() - start < 1_000_000_000);
    }
}
