//! Optional real-time settings (`--rt`): SCHED_FIFO priority, locked memory, CPU affinity.
//!
//! Each setting is tried independently; one that is not permitted (no `CAP_SYS_NICE`, an
//! `RLIMIT_MEMLOCK` too small, a CPU that does not exist) yields a clear message and the process
//! carries on without it. Nothing here requires root.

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
    pub result: Result<String, String>,
}

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Applies the settings to the calling thread/process; never fails, reports each outcome.
pub fn apply(s: &RtSettings) -> Vec<RtOutcome> {
    let mut out = Vec::new();
    if let Some(prio) = s.fifo_priority {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: `param` is a valid sched_param; pid 0 = the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        out.push(RtOutcome {
            setting: "sched_fifo",
            result: if rc == 0 {
                Ok(format!("SCHED_FIFO priority {prio}"))
            } else {
                Err(format!(
                    "SCHED_FIFO priority {prio} not permitted ({}); needs CAP_SYS_NICE or an \
                     RLIMIT_RTPRIO >= {prio}; running with the default scheduler",
                    errno_text()
                ))
            },
        });
    }
    if s.lock_memory {
        // SAFETY: plain syscall with flag arguments.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        out.push(RtOutcome {
            setting: "mlockall",
            result: if rc == 0 {
                Ok("memory locked (MCL_CURRENT | MCL_FUTURE)".into())
            } else {
                Err(format!(
                    "mlockall not permitted ({}); raise RLIMIT_MEMLOCK (ulimit -l) or grant \
                     CAP_IPC_LOCK; pages may fault",
                    errno_text()
                ))
            },
        });
    }
    if let Some(cpu) = s.cpu {
        // SAFETY: an all-zero cpu_set_t is the empty set.
        let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
        let rc = if cpu < libc::CPU_SETSIZE as usize {
            // SAFETY: `cpu` is below CPU_SETSIZE; `set` is valid; pid 0 = calling thread.
            unsafe {
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
            }
        } else {
            -1
        };
        out.push(RtOutcome {
            setting: "affinity",
            result: if rc == 0 {
                Ok(format!("pinned to CPU {cpu}"))
            } else {
                Err(format!(
                    "cannot pin to CPU {cpu} ({}); running unpinned",
                    errno_text()
                ))
            },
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
