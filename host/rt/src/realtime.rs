//! Optional real-time settings (`--rt`): SCHED_FIFO priority, locked memory, CPU affinity.
//!
//! Each setting is tried independently; one that is not permitted (no `CAP_SYS_NICE`, an
//! `RLIMIT_MEMLOCK` too small, a CPU that does not exist) yields a clear message and the process
//! carries on without it. Nothing here requires root.

use std::fmt;

/// Which settings to try.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RtSettings {
    /// SCHED_FIFO priority (1..=99), `None` = keep the default scheduler.
    pub fifo_priority: Option<i32>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: bool,
    /// Pin the calling thread to this CPU.
    pub cpu: Option<usize>,
}

/// Outcome of one setting, printed by the CLI.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RtOutcome {
    /// `"sched_fifo"`, `"mlockall"` or `"affinity"`.
    pub setting: &'static str,
    /// Applied or why not.
    pub result: Result<RtApplied, RtRefused>,
}

/// A setting that took effect.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RtApplied {
    /// The thread runs under SCHED_FIFO at this priority.
    Fifo {
        /// 1..=99.
        priority: i32,
    },
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` succeeded.
    MemoryLocked,
    /// The thread is pinned to this CPU.
    Pinned {
        /// CPU index.
        cpu: usize,
    },
}

impl fmt::Display for RtApplied {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RtApplied::Fifo { priority } => write!(f, "SCHED_FIFO priority {priority}"),
            RtApplied::MemoryLocked => f.write_str("memory locked (MCL_CURRENT | MCL_FUTURE)"),
            RtApplied::Pinned { cpu } => write!(f, "pinned to CPU {cpu}"),
        }
    }
}

/// A setting the OS refused (`errno` is the OS error number); the process carries on without it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum RtRefused {
    /// `sched_setscheduler(SCHED_FIFO)` failed.
    #[error(
        "SCHED_FIFO priority {priority} not permitted ({}); needs CAP_SYS_NICE or an \
         RLIMIT_RTPRIO >= {priority}; running with the default scheduler",
        os_error(*errno)
    )]
    Fifo {
        /// The priority asked for.
        priority: i32,
        /// OS error number.
        errno: i32,
    },
    /// `mlockall` failed.
    #[error(
        "mlockall not permitted ({}); raise RLIMIT_MEMLOCK (ulimit -l) or grant \
         CAP_IPC_LOCK; pages may fault",
        os_error(*errno)
    )]
    MemoryLock {
        /// OS error number.
        errno: i32,
    },
    /// `sched_setaffinity` failed.
    #[error("cannot pin to CPU {cpu} ({}); running unpinned", os_error(*errno))]
    Affinity {
        /// The CPU asked for.
        cpu: usize,
        /// OS error number.
        errno: i32,
    },
    /// The CPU index does not fit a `cpu_set_t`.
    #[error("cannot pin to CPU {cpu} (beyond CPU_SETSIZE {max}); running unpinned")]
    CpuOutOfRange {
        /// The CPU asked for.
        cpu: usize,
        /// `CPU_SETSIZE`.
        max: usize,
    },
}

fn os_error(errno: i32) -> std::io::Error {
    std::io::Error::from_raw_os_error(errno)
}

fn last_errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// Applies the settings to the calling thread/process; never fails, reports each outcome.
pub fn apply(s: &RtSettings) -> Vec<RtOutcome> {
    let mut out = Vec::new();
    if let Some(priority) = s.fifo_priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `param` is a valid sched_param; pid 0 = the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        out.push(RtOutcome {
            setting: "sched_fifo",
            result: if rc == 0 {
                Ok(RtApplied::Fifo { priority })
            } else {
                Err(RtRefused::Fifo {
                    priority,
                    errno: last_errno(),
                })
            },
        });
    }
    if s.lock_memory {
        // SAFETY: plain syscall with flag arguments.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        out.push(RtOutcome {
            setting: "mlockall",
            result: if rc == 0 {
                Ok(RtApplied::MemoryLocked)
            } else {
                Err(RtRefused::MemoryLock {
                    errno: last_errno(),
                })
            },
        });
    }
    if let Some(cpu) = s.cpu {
        let max = libc::CPU_SETSIZE as usize;
        let result = if cpu < max {
            // SAFETY: an all-zero cpu_set_t is the empty set.
            let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
            // SAFETY: `cpu` is below CPU_SETSIZE; `set` is valid; pid 0 = calling thread.
            let rc = unsafe {
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            if rc == 0 {
                Ok(RtApplied::Pinned { cpu })
            } else {
                Err(RtRefused::Affinity {
                    cpu,
                    errno: last_errno(),
                })
            }
        } else {
            Err(RtRefused::CpuOutOfRange { cpu, max })
        };
        out.push(RtOutcome {
            setting: "affinity",
            result,
        });
    }
    out
}

/// Applies and prints each outcome to stderr (`rt: …`).
pub fn apply_and_report(s: &RtSettings) {
    for o in apply(s) {
        match o.result {
            Ok(m) => crate::errln!("rt: {}: {m}", o.setting),
            Err(m) => crate::errln!("rt: {}: {m}", o.setting),
        }
    }
}

/// Puts the calling thread back on the default scheduler (SCHED_OTHER) and every CPU: for
/// helper threads spawned by a real-time thread (they inherit its policy and pinning). Lowering
/// the priority is always permitted; failures are ignored (the thread merely stays real-time).
pub fn demote_current_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `param` is a valid sched_param; pid 0 = the calling thread.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    // SAFETY: an all-zero cpu_set_t is the empty set; CPU_SET indices are below CPU_SETSIZE.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    for c in 0..cpus.min(libc::CPU_SETSIZE as usize) {
        // SAFETY: `c` < CPU_SETSIZE; `set` is valid.
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    // SAFETY: `set` is a valid cpu_set_t of the given size; pid 0 = the calling thread.
    unsafe { libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A CPU index beyond `cpu_set_t` is refused by name before any syscall (it used to report
    /// whatever `errno` an earlier call had left).
    #[test]
    fn a_cpu_beyond_the_set_size_is_refused_naming_it() {
        let out = apply(&RtSettings {
            fifo_priority: None,
            lock_memory: false,
            cpu: Some(5000),
        });
        assert_eq!(
            out,
            vec![RtOutcome {
                setting: "affinity",
                result: Err(RtRefused::CpuOutOfRange {
                    cpu: 5000,
                    max: 1024
                }),
            }]
        );
        let Err(e) = &out[0].result else {
            unreachable!()
        };
        assert_eq!(
            e.to_string(),
            "cannot pin to CPU 5000 (beyond CPU_SETSIZE 1024); running unpinned"
        );
    }

    /// An OS refusal carries the errno and prints the OS's text for it.
    #[test]
    fn a_refusal_prints_the_os_error_text() {
        let e = RtRefused::MemoryLock { errno: libc::EPERM };
        assert!(
            e.to_string().starts_with(
                "mlockall not permitted (Operation not permitted (os error 1)); raise"
            ),
            "{e}"
        );
    }
}
