//! The simulated modules on a real bus, in real time: [`bridge_realtime`] runs the world behind a
//! `sim::world::SimBusClient` paced by the wall clock and bridges it onto any
//! [`CanBus`] — in practice a kernel SocketCAN interface (`modrob sim --socketcan vcan0`).
//!
//! Every frame the modules send goes through the simulated bus first (arbitration, bit timing
//! at the configured bit rate), and is written to the kernel bus when it completes on the
//! simulated wire — so frames appear in arbitration order and never faster than the bit rate
//! allows. Every frame another program writes to the kernel bus is put on the simulated bus as
//! the host node's frame at the current virtual time. Virtual time follows the wall clock; when
//! the simulation falls behind (a loaded machine), each frame written late is counted and a
//! warning is logged at most once a second, with the lateness.

use std::sync::atomic::{AtomicBool, Ordering};

use modrob_canopen::bus::{BusError, CanBus};
use protocol::time::Duration;
use sim::world::SimBusClient;

/// A frame written later than this after it completed on the simulated bus counts as late.
pub const LATE: Duration = Duration::from_millis(1);

/// What a real-time bridge run did (accumulates over calls).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BridgeStats {
    /// Frames from the kernel bus put on the simulated bus.
    pub frames_in: u64,
    /// Frames from the simulated bus written to the kernel bus.
    pub frames_out: u64,
    /// Frames written more than [`LATE`] after they completed on the simulated bus.
    pub late_frames: u64,
    /// The largest such lateness, µs.
    pub max_late_us: u64,
    /// Frames from the kernel bus the simulated bus refused (host send queue full, bus-off).
    pub dropped_in: u64,
    /// Frames of the simulation the kernel bus refused after its retries (transmit queue full).
    pub dropped_out: u64,
    /// Largest lag of virtual time behind the wall clock after an advance, µs: how far the
    /// simulation fell behind real time.
    pub max_lag_us: u64,
}

/// Why a bridge run ended early.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The kernel bus failed (interface gone, an I/O error); the message names it.
    #[error("{0}")]
    Bus(#[from] BusError),
}

/// The wall clock ↔ virtual time pairing of a real-time run, kept across
/// [`Bridge::run`] calls (a long run in chunks drifts no more than a single call).
pub struct Bridge {
    wall0: std::time::Instant,
    v0: protocol::time::Instant,
    /// What the run did so far.
    pub stats: BridgeStats,
    last_warn: Option<std::time::Instant>,
    down_logged: bool,
}

impl Bridge {
    /// Pairs the wall clock now with `sim`'s virtual time now.
    pub fn start(sim: &SimBusClient) -> Self {
        Bridge {
            wall0: std::time::Instant::now(),
            v0: sim.now(),
            stats: BridgeStats::default(),
            last_warn: None,
            down_logged: false,
        }
    }

    /// Virtual time the wall clock says it is.
    fn wall(&self) -> protocol::time::Instant {
        self.v0 + self.wall0.elapsed()
    }

    /// One line for `report`, at most once a second.
    fn behind(&mut self, what: &str, us: u64, report: &mut dyn FnMut(&str)) {
        if self.last_warn.is_none_or(|w| w.elapsed().as_secs() >= 1) {
            report(&format!(
                "behind real time: {what} {:.1} ms ({} late frames so far)",
                us as f64 / 1000.0,
                self.stats.late_frames
            ));
            self.last_warn = Some(std::time::Instant::now());
        }
    }

    /// Runs the world behind `sim` in real time until virtual time `until` (`None`: until
    /// `stop`), bridging it onto `bus`; notable events (falling behind real time — at most once
    /// a second —, controller error reports, the interface going down or coming back) are passed
    /// to `report` as one line each. Ends early on a stop request or a failure of `bus` other
    /// than a full transmit queue, a controller error report or the interface being down (those
    /// are reported and the run goes on: an interface brought up again carries on).
    pub fn run<B: CanBus + ?Sized>(
        &mut self,
        sim: &mut SimBusClient,
        bus: &mut B,
        until: Option<protocol::time::Instant>,
        stop: Option<&AtomicBool>,
        report: &mut dyn FnMut(&str),
    ) -> Result<(), BridgeError> {
        let end = until;
        loop {
            if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
                return Ok(());
            }
            let mut target = self.wall();
            if let Some(e) = end {
                target = target.min(e);
            }
            // Advance to the wall clock, writing every frame the host node receives.
            loop {
                match sim.recv_timed(target) {
                    Ok(Some((t, f))) => {
                        let late = self.wall().as_micros().saturating_sub(t.as_micros());
                        if u128::from(late) > LATE.as_micros() {
                            self.stats.late_frames += 1;
                            self.stats.max_late_us = self.stats.max_late_us.max(late);
                            self.behind(
                                "a frame went out after it completed on the simulated bus by",
                                late,
                                report,
                            );
                        }
                        match bus.send(&f) {
                            Ok(()) => {
                                self.stats.frames_out += 1;
                                if self.down_logged {
                                    report("the interface carries frames again");
                                    self.down_logged = false;
                                }
                            }
                            Err(BusError::TxFull) => self.stats.dropped_out += 1,
                            Err(e @ BusError::InterfaceDown { .. }) => {
                                self.stats.dropped_out += 1;
                                if !self.down_logged {
                                    report(&format!(
                                        "{e}: frames of the simulated modules are dropped"
                                    ));
                                    self.down_logged = true;
                                }
                            }
                            Err(e) => return Err(e.into()),
                        }
                    }
                    Ok(None) => break,
                    Err(e) => report(&format!("simulated bus: {e}")),
                }
            }
            let lag = self
                .wall()
                .as_micros()
                .saturating_sub(sim.now().as_micros());
            if end.is_none_or(|e| sim.now() < e) && u128::from(lag) > 10 * LATE.as_micros() {
                self.stats.max_lag_us = self.stats.max_lag_us.max(lag);
                self.behind("the simulation lags the wall clock by", lag, report);
            }
            // Wait for a frame from the kernel bus until the next simulated event is due (at
            // most 1 ms, to notice a stop request; at least a look at what is there, also when
            // the simulation is behind).
            let next = sim.world_mut().next_event_time();
            let wait_us = next.map_or(1000, |t| t.as_micros().saturating_sub(target.as_micros()));
            let deadline = bus.now() + Duration::from_micros(wait_us.clamp(20, 1000));
            match bus.recv(deadline) {
                Ok(Some(f)) => {
                    // The frame is put on the simulated bus at the current wall time.
                    let now = self.wall();
                    let now = end.map_or(now, |e| now.min(e));
                    sim.advance_until(now.max(sim.now()));
                    match sim.send(&f) {
                        Ok(()) => self.stats.frames_in += 1,
                        Err(e) => {
                            self.stats.dropped_in += 1;
                            report(&format!("frame {f:?} from the kernel bus dropped: {e}"));
                        }
                    }
                }
                Ok(None) => {}
                Err(e @ (BusError::ErrorFrame { .. } | BusError::BusOff)) => {
                    report(&format!("{e}"));
                }
                Err(e @ BusError::InterfaceDown { .. }) => {
                    if !self.down_logged {
                        report(&format!("{e}"));
                        self.down_logged = true;
                    }
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                Err(e) => return Err(e.into()),
            }
            if end.is_some_and(|e| sim.now() >= e) {
                return Ok(());
            }
        }
    }
}
