//! A blocking view of the bus: a [`CanBus`] plus frame counting, host-CPU accounting and the
//! bookkeeping of frames no exchange asked for (boot-ups, heartbeats).
//!
//! Commissioning no longer uses it (it is a pump over `protocol::master`, see [`super::pump`]);
//! used by `cyclic/` (configuration, SDO), `watch`, `modrob-update`, the swarm and `modrob bus`
//! until those are moved onto the sans-IO master as well (issue 15).
//!
//! **Every wait is bounded and interruptible.** [`BlockingBus::recv`] waits in slices of at most
//! [`STOP_SLICE`] (bus clock) and between slices checks the stop flag ([`BlockingBus::set_stop`]: a
//! SIGINT/SIGTERM handler's flag → [`BusError::Interrupted`]) and the total bound of the exchange
//! running ([`BlockingBus::bound`] → [`BusError::Bound`] naming the exchange and its node). A flood of
//! frames therefore cannot keep a wait alive past its bound, and a signal ends it within one slice.
//!
//! Host CPU time is the calling thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`) minus the time
//! spent inside the backend's `send`/`recv`: for the in-process simulated bus those calls run the
//! simulated modules, which is not host work.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration as StdDuration;

use protocol::cob::{self, Cob, NodeId};
use protocol::time::Instant;
use protocol::wire::CanFrame;
use protocol::wire::bit_time::frame_time_ns;

use crate::bus::{BusError, CanBus};

/// CPU time of the calling thread.
pub fn thread_cpu() -> StdDuration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_THREAD_CPUTIME_ID is supported on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return StdDuration::ZERO;
    }
    StdDuration::new(
        u64::try_from(ts.tv_sec).unwrap_or(0),
        u32::try_from(ts.tv_nsec).unwrap_or(0),
    )
}

/// Longest single wait of [`BlockingBus::recv`] between two checks of the stop flag (bus clock: wall
/// time on a real bus, virtual time on the simulated one).
pub const STOP_SLICE: protocol::time::Duration = protocol::time::Duration::from_millis(20);

/// Distinct identifiers of foreign frames [`BlockingBus`] keeps (see [`BlockingBus::foreign`]).
pub const FOREIGN_IDS: usize = 8;

/// A stop request shared with a signal handler or another thread (compared by address).
#[derive(Clone, Copy, Debug)]
pub struct StopFlag(pub &'static AtomicBool);

impl StopFlag {
    /// Whether a stop was requested.
    pub fn is_set(self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

impl PartialEq for StopFlag {
    fn eq(&self, other: &Self) -> bool {
        std::ptr::eq(self.0, other.0)
    }
}

/// A total time bound of an exchange (a commissioning phase, one module's upload), see
/// [`BlockingBus::bound`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Bound {
    /// Bus time the exchange must have ended by.
    pub until: Instant,
    /// The exchange and its node, for the error.
    pub what: String,
    /// The bound as given.
    pub limit: protocol::time::Duration,
}

/// Something a node announced on its own while the master was busy with something else.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unsolicited {
    /// NMT boot-up (0x700 + node, one byte 0x00) at this bus time.
    BootUp(NodeId, Instant),
    /// Heartbeat with this NMT state code.
    Heartbeat(NodeId, u8, Instant),
}

/// The bus with counters. See the module documentation.
pub struct BlockingBus<'a, B: CanBus + ?Sized> {
    bus: &'a mut B,
    /// Frames sent by the host.
    pub sent: u64,
    /// Frames received by the host.
    pub received: u64,
    /// Frames received that were not LSS answers (0x7E4): what else the bus carried — a busy
    /// bus or a flooding node explains LSS answers that never came.
    pub foreign: u64,
    /// The first [`FOREIGN_IDS`] distinct identifiers of those frames.
    pub foreign_ids: Vec<u32>,
    io_cpu: StdDuration,
    unsolicited: Vec<Unsolicited>,
    bitrate: u32,
    tx_done: Instant,
    stop: Option<StopFlag>,
    bound: Option<Bound>,
}

impl<'a, B: CanBus + ?Sized> BlockingBus<'a, B> {
    /// Wraps `bus`, whose bit rate is assumed to be 1 Mbit/s (see [`BlockingBus::with_bitrate`]).
    pub fn new(bus: &'a mut B) -> Self {
        Self::with_bitrate(bus, 1_000_000)
    }

    /// Wraps `bus` running at `bitrate` bit/s (used to estimate when queued frames are sent).
    pub fn with_bitrate(bus: &'a mut B, bitrate: u32) -> Self {
        let now = bus.now();
        BlockingBus {
            bus,
            sent: 0,
            received: 0,
            foreign: 0,
            foreign_ids: Vec::with_capacity(FOREIGN_IDS),
            io_cpu: StdDuration::ZERO,
            unsolicited: Vec::with_capacity(256),
            bitrate: bitrate.max(1),
            tx_done: now,
            stop: None,
            bound: None,
        }
    }

    /// Waits end with [`BusError::Interrupted`] once `stop` is set (`None`: never).
    pub fn set_stop(&mut self, stop: Option<StopFlag>) {
        self.stop = stop;
    }

    /// Whether the stop flag is set.
    pub fn stopped(&self) -> bool {
        self.stop.is_some_and(StopFlag::is_set)
    }

    /// From now on, waits end with [`BusError::Bound`] once `limit` (bus clock) has passed;
    /// returns the bound it replaces (give it to [`BlockingBus::restore_bound`]).
    pub fn bound(&mut self, what: String, limit: protocol::time::Duration) -> Option<Bound> {
        let until = self.now() + limit;
        self.bound.replace(Bound { until, what, limit })
    }

    /// Puts back the bound [`BlockingBus::bound`] replaced, pushed back by `pause` (time spent in the
    /// inner exchange that the outer bound does not count).
    pub fn restore_bound(&mut self, prev: Option<Bound>, pause: protocol::time::Duration) {
        self.bound = prev.map(|mut b| {
            b.until += pause;
            b
        });
    }

    /// Extends the running bound by `more` (e.g. one more module addressed).
    pub fn extend_bound(&mut self, more: protocol::time::Duration) {
        if let Some(b) = &mut self.bound {
            b.until += more;
            b.limit += more;
        }
    }

    /// Ends the running bound.
    pub fn clear_bound(&mut self) {
        self.bound = None;
    }

    /// `Err` if the stop flag is set or the bound has passed.
    pub fn check(&self) -> Result<(), BusError> {
        if self.stopped() {
            return Err(BusError::Interrupted);
        }
        if let Some(b) = &self.bound
            && self.bus.now() >= b.until
        {
            return Err(BusError::Bound {
                what: b.what.clone(),
                limit_ms: u64::try_from(b.limit.as_millis()).unwrap_or(u64::MAX),
            });
        }
        Ok(())
    }

    /// Worst-case transmission time of `f` on this bus (stuffing included).
    pub fn frame_time(&self, f: &CanFrame) -> protocol::time::Duration {
        protocol::time::Duration::from_nanos(frame_time_ns(f, self.bitrate, true))
    }

    /// Estimated end of transmission of everything the host queued: own frames back to back
    /// (worst-case stuffing), pushed back by every frame received while they waited. Own frames
    /// are not echoed, so windows that wait for an answer start here.
    pub fn tx_done(&self) -> Instant {
        self.tx_done.max(self.bus.now())
    }

    /// The bus clock.
    pub fn now(&self) -> Instant {
        self.bus.now()
    }

    /// CPU time spent inside the backend so far.
    pub fn io_cpu(&self) -> StdDuration {
        self.io_cpu
    }

    /// Queues a frame.
    pub fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        let t0 = thread_cpu();
        let r = self.bus.send(f);
        self.io_cpu += thread_cpu().saturating_sub(t0);
        if r.is_ok() {
            self.sent += 1;
            self.tx_done = self.tx_done() + self.frame_time(f);
        }
        r
    }

    /// The next frame until `deadline`; boot-ups and heartbeats are also noted (see
    /// [`BlockingBus::take_unsolicited`]) and still returned. Waits in slices of [`STOP_SLICE`]; ends
    /// with an error when the stop flag is set or the running bound passes (module docs).
    pub fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        let f = loop {
            self.check()?;
            let now = self.bus.now();
            let mut until = deadline.min(now + STOP_SLICE);
            if let Some(b) = &self.bound {
                until = until.min(b.until);
            }
            let t0 = thread_cpu();
            let r = self.bus.recv(until);
            self.io_cpu += thread_cpu().saturating_sub(t0);
            match r? {
                Some(f) => break Some(f),
                None if self.bus.now() >= deadline => break None,
                None => {}
            }
        };
        if let Some(f) = &f {
            self.received += 1;
            let now = self.bus.now();
            if self.tx_done > now {
                // It took the bus while our frames waited.
                self.tx_done += self.frame_time(f);
            }
            self.note(f);
        }
        Ok(f)
    }

    fn note(&mut self, f: &CanFrame) {
        let raw = f.raw_id();
        if f.cob_id() != Some(cob::LSS_SLAVE_TO_MASTER) {
            self.foreign += 1;
            if self.foreign_ids.len() < FOREIGN_IDS && !self.foreign_ids.contains(&raw) {
                self.foreign_ids.push(raw);
            }
        }
        let Some(id) = f.cob_id() else { return };
        if let Cob::Heartbeat(node) = Cob::classify(id)
            && let [state] = f.payload()
        {
            let now = self.bus.now();
            self.unsolicited.push(if *state == 0 {
                Unsolicited::BootUp(node, now)
            } else {
                Unsolicited::Heartbeat(node, *state, now)
            });
        }
    }

    /// Boot-ups and heartbeats noted since the last call.
    pub fn take_unsolicited(&mut self) -> Vec<Unsolicited> {
        std::mem::take(&mut self.unsolicited)
    }

    /// Boot-ups noted and not yet taken (without taking them).
    pub fn boot_ups(&self) -> impl Iterator<Item = NodeId> + '_ {
        self.unsolicited.iter().filter_map(|u| match u {
            Unsolicited::BootUp(n, _) => Some(*n),
            Unsolicited::Heartbeat(..) => None,
        })
    }

    /// Receives and discards frames until the bus has been silent until `deadline`.
    pub fn drain_until(&mut self, deadline: Instant) -> Result<(), BusError> {
        while self.recv(deadline)?.is_some() {}
        Ok(())
    }

    /// Sends an NMT command to `node` (`None` = all nodes).
    pub fn nmt(&mut self, command: u8, node: Option<NodeId>) -> Result<(), BusError> {
        let data = [command, node.map_or(0, NodeId::get)];
        match CanFrame::new_standard(cob::NMT, &data) {
            Some(f) => self.send(&f),
            None => Ok(()),
        }
    }
}
