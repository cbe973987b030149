//! The pump loop between a [`CanBus`] and the sans-IO master `protocol::master::Master`: hand
//! out the master's frames, wait for the next frame or deadline, feed it back, pass its events
//! on. The master never reads a clock; the pump gives it the bus clock ([`CanBus::now`]: the
//! virtual time of the simulated bus, the monotonic wall clock of SocketCAN/socketcand — both
//! are already `protocol::time::Instant`, so the mapping is the identity) and owns everything
//! that is about the host rather than the protocol:
//!
//! * every wait is bounded: by the master's next deadline and by [`STOP_SLICE`] (bus clock),
//!   so a stop flag ends the run within one slice of a SIGINT/SIGTERM
//!   ([`BusError::Interrupted`]), and the caller's total time bounds (`check`, called every
//!   turn whatever the bus carries: a flood of frames cannot keep a phase alive) are enforced
//!   within a slice;
//! * a full transmit queue ([`BusError::TxFull`]) keeps the frame and retries shortly;
//! * frames, foreign traffic and the CPU time spent inside the bus backend are counted;
//! * on a wall-clock bus ([`CanBus::wall_clock`]) the master runs on the clock of
//!   [`super::timing::WireTiming`]: windows counted from the echo of our frames, frames at the
//!   time they were on the bus, no silence concluded while the host overslept or answers are
//!   known to be slow, and a frame never echoed is a busy bus ([`BusError::NotOnWire`]). The
//!   caller's `check` and `on_event` see the bus clock.

use std::time::Duration as StdDuration;

use protocol::master::{Event, Master};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use super::blocking::{FOREIGN_IDS, STOP_SLICE, StopFlag, thread_cpu};
use super::timing::{Diagnosis, WireTiming};
use crate::bus::{BusError, CanBus};

/// How soon a frame refused with [`BusError::TxFull`] is offered again.
const TX_RETRY: Duration = Duration::from_micros(50);

/// Counters of one pump.
#[derive(Clone, Debug, Default)]
pub struct PumpStats {
    /// Frames handed to the bus.
    pub sent: u64,
    /// Frames received.
    pub received: u64,
    /// Received frames that are neither LSS answers nor SDO/NMT traffic of the nodes the
    /// master knows: 0x7E4, 0x581..=0x5FF and 0x701..=0x77F are not foreign.
    pub foreign: u64,
    /// The first distinct identifiers of foreign frames (at most [`FOREIGN_IDS`]).
    pub foreign_ids: Vec<u32>,
    /// CPU time spent inside the bus backend's `send`/`recv` (for the simulated bus: running the
    /// simulated modules).
    pub io_cpu: StdDuration,
    /// The last frame handed to the bus (a bus error belongs to its exchange).
    pub last_sent: Option<CanFrame>,
}

/// Why a pump run ended without a final event of the master.
#[derive(Debug)]
pub enum PumpError<E> {
    /// The bus failed, or the stop flag was set ([`BusError::Interrupted`]).
    Bus(BusError),
    /// The caller's check refused to go on (a total time bound).
    Check(E),
}

/// A pump over one bus.
pub struct Pump<'a, B: CanBus + ?Sized> {
    bus: &'a mut B,
    stop: Option<StopFlag>,
    backlog: Option<CanFrame>,
    /// The master's clock on a wall-clock bus (`None`: the bus clock is exact).
    timing: Option<WireTiming>,
    /// Counters.
    pub stats: PumpStats,
}

impl<'a, B: CanBus + ?Sized> Pump<'a, B> {
    /// A pump over `bus`; with `stop`, every wait ends within [`STOP_SLICE`] of it being set.
    pub fn new(bus: &'a mut B, stop: Option<StopFlag>) -> Self {
        let timing = bus.wall_clock().then(|| {
            WireTiming::new(
                bus.echoes(),
                protocol::master::Config::default().lss_quiet,
                protocol::master::Config::default().sdo.timeout,
            )
        });
        Pump {
            bus,
            stop,
            backlog: None,
            timing,
            stats: PumpStats::default(),
        }
    }

    /// Tells the pump the master's windows (for telling late answers from slow ones).
    pub fn set_windows(&mut self, cfg: &protocol::master::Config) {
        if let Some(t) = self.timing.as_mut() {
            *t = WireTiming::new(self.bus.echoes(), cfg.lss_quiet, cfg.sdo.timeout);
        }
    }

    /// What the pump saw of the bus's timing (`None` on an exact bus clock).
    pub fn diagnosis(&self) -> Option<&Diagnosis> {
        self.timing.as_ref().map(|t| &t.diag)
    }

    /// The bus clock.
    pub fn now(&self) -> Instant {
        self.bus.now()
    }

    /// The master's clock now: what to give `Master::commission`/`configure`.
    pub fn master_now(&mut self) -> Instant {
        let now = self.bus.now();
        self.master_time(now)
    }

    /// The master's clock at bus time `bus`.
    fn master_time(&mut self, bus: Instant) -> Instant {
        match self.timing.as_mut() {
            Some(t) => t.master_time(bus),
            None => bus,
        }
    }

    fn note_foreign(&mut self, f: &CanFrame) {
        let Some(id) = f.cob_id() else { return };
        let known = id == protocol::cob::LSS_SLAVE_TO_MASTER
            || (0x581..=0x5FF).contains(&id)
            || (0x701..=0x77F).contains(&id);
        if known {
            return;
        }
        self.stats.foreign += 1;
        let id = u32::from(id);
        if self.stats.foreign_ids.len() < FOREIGN_IDS && !self.stats.foreign_ids.contains(&id) {
            self.stats.foreign_ids.push(id);
        }
    }

    /// Runs `master` (already started by the caller at [`Pump::now`]) until its final event
    /// (`Commissioned`, `Configured` or `Failed`), which is returned. `check(master, now)` is
    /// called every turn and may end the run (total time bounds); `on_event` sees every event
    /// with the bus time it was polled.
    pub fn drive<const N: usize, E>(
        &mut self,
        master: &mut Master<N>,
        mut check: impl FnMut(&Master<N>, Instant) -> Result<(), E>,
        mut on_event: impl FnMut(&Master<N>, Instant, &Event),
    ) -> Result<Event, PumpError<E>> {
        loop {
            let now = self.bus.now();
            let mnow = self.master_time(now);
            // Hand out frames; a full queue keeps the rest for the next turn.
            while let Some(f) = self.backlog.take().or_else(|| master.poll_transmit(mnow)) {
                let cpu = thread_cpu();
                let r = self.bus.send(&f);
                self.stats.io_cpu += thread_cpu().saturating_sub(cpu);
                match r {
                    Ok(()) => {
                        self.stats.sent += 1;
                        self.stats.last_sent = Some(f);
                        if let Some(t) = self.timing.as_mut() {
                            t.on_sent(&f, now);
                        }
                    }
                    Err(BusError::TxFull) => {
                        self.backlog = Some(f);
                        break;
                    }
                    Err(e) => {
                        self.stats.last_sent = Some(f);
                        return Err(PumpError::Bus(e));
                    }
                }
            }
            while let Some(e) = master.poll_event() {
                on_event(master, now, &e);
                if matches!(
                    e,
                    Event::Commissioned { .. } | Event::Configured { .. } | Event::Failed(_)
                ) {
                    return Ok(e);
                }
            }
            check(master, now).map_err(PumpError::Check)?;
            if self.stop.is_some_and(StopFlag::is_set) {
                return Err(PumpError::Bus(BusError::Interrupted));
            }
            if let Some((f, waited)) = self.timing.as_ref().and_then(|t| t.echo_overdue(now)) {
                return Err(PumpError::Bus(BusError::NotOnWire {
                    id: u32::from(f.cob_id().unwrap_or(0)),
                    waited_ms: u64::try_from(waited.as_millis()).unwrap_or(u64::MAX),
                }));
            }
            // Every wait ends within a stop slice, so that the stop flag and `check` (whose
            // bounds the master does not know) are looked at again.
            let slice = now + STOP_SLICE;
            let asked = match (&self.timing, master.poll_timeout()) {
                (Some(t), Some(d)) => t.bus_deadline(d),
                (None, d) => d,
                (Some(_), None) => None,
            };
            let mut deadline = asked.map_or(slice, |t| t.min(slice));
            if self.backlog.is_some() {
                deadline = deadline.min(now + TX_RETRY);
            }
            let cpu = thread_cpu();
            let r = self.bus.recv_timed(deadline);
            self.stats.io_cpu += thread_cpu().saturating_sub(cpu);
            match r {
                Ok(Some(rx)) if rx.echo => {
                    if let Some(t) = self.timing.as_mut() {
                        t.on_echo(&rx.frame, rx.at);
                    }
                }
                Ok(Some(rx)) => {
                    self.stats.received += 1;
                    self.note_foreign(&rx.frame);
                    let at = match self.timing.as_mut() {
                        Some(t) => t.on_frame(&rx.frame, rx.at),
                        None => self.bus.now(),
                    };
                    master.handle_frame(at, &rx.frame);
                }
                Ok(None) => {
                    let woke = self.bus.now();
                    if let (Some(t), Some(asked)) = (self.timing.as_mut(), asked)
                        && woke >= asked
                        && t.before_timeout(asked, woke).is_some()
                    {
                        // Held back: wait for answers with the master's clock standing still.
                        continue;
                    }
                    let at = self.master_time(woke);
                    master.handle_timeout(at);
                }
                Err(e) => return Err(PumpError::Bus(e)),
            }
        }
    }
}
