//! The pump of [`CyclicMaster`]: the sans-IO machine ([`protocol::master::cyclic::Cyclic`]) over
//! any [`CanBus`] — frames to send go out, `recv` waits until the machine's next deadline, what
//! arrives goes in. One control period and the drive-state changes (quick stop, enable, stop)
//! are commands to the machine, pumped until their event. Virtual and real time differ only in
//! what the bus's `recv` and `now` do.

use protocol::cob::NodeId;
use protocol::master::cyclic::{Action, Event, Pace};
use protocol::record::JointType;
use protocol::time::{Duration, Instant};
use protocol::wire::bit_time::frame_bits;

use super::{CycleBudget, CycleStats, CyclicError, CyclicMaster, JointSample, TpdoLayout};
use crate::bus::{BusError, CanBus};
use crate::commission::StopFlag;

/// Total time bound of [`CyclicMaster::stop`] and [`CyclicMaster::quick_stop`], bus clock:
/// well inside the 1 s in which a signal must end `modrob bus` (a healthy arm comes to rest in
/// a few ms).
pub const STOP_BOUND: Duration = Duration::from_millis(600);

/// Longest single wait of a pump with a stop flag between two checks of the flag (bus clock).
const STOP_SLICE: Duration = Duration::from_millis(20);

/// What a pump waits for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Until {
    /// [`Event::Sampled`]: one control period.
    Sampled,
    /// [`Event::Done`] of this command.
    Done(Action),
}

impl CyclicMaster {
    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.machine.dof()
    }

    /// Control period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The TPDO layout in use.
    pub fn layout(&self) -> TpdoLayout {
        self.layout
    }

    /// The computed per-cycle budget of the chosen layout.
    pub fn budget(&self) -> CycleBudget {
        self.budget
    }

    /// Counters so far.
    pub fn stats(&self) -> CycleStats {
        let c = self.machine.counters();
        CycleStats {
            cycles: c.cycles,
            missed_tpdos: c.missed_tpdos,
            late_tpdos: c.late_tpdos,
            overruns: c.overruns,
            max_collect_us: c.max_collect.as_micros() as u64,
            ..self.stats
        }
    }

    /// Node-IDs of the joints, in joint order.
    pub fn joint_nodes(&self) -> impl Iterator<Item = u8> + '_ {
        (0..self.dof()).filter_map(|j| self.machine.joint(j).map(|s| s.node.get()))
    }

    /// Encoder resolution of joint `j`: one count, rad (m for prismatic).
    pub fn resolution(&self, j: usize) -> f64 {
        self.scale(j)
    }

    fn scale(&self, j: usize) -> f64 {
        let cpr = f64::from(self.machine.counts_per_rev(j));
        match self.machine.joint(j).map(|s| s.joint_type) {
            Some(JointType::Prismatic) => 1.0 / cpr,
            _ => core::f64::consts::TAU / cpr,
        }
    }

    /// Torque frames per cycle.
    pub fn torque_frames(&self) -> usize {
        self.machine.torque_frames()
    }

    /// A sample buffer of the right size for [`Self::cycle`].
    pub fn sample_buffer(&self) -> JointSample {
        let n = self.dof();
        JointSample {
            time: self.machine.next_sync(),
            q: vec![0.0; n],
            dq: vec![0.0; n],
            has_velocity: self.layout == TpdoLayout::PositionVelocity,
            counts: vec![0; n],
            stale: vec![true; n],
        }
    }

    /// The ‰ value sent for `tau` N·m on joint `j` (module docs: rounding and clamping).
    pub fn permille(&self, j: usize, tau: f64) -> i16 {
        self.machine.permille(j, tau)
    }

    /// The largest ‰ command of joint `j` (the record's torque limit in ‰ of rated torque).
    pub fn max_permille(&self, j: usize) -> i16 {
        self.machine.max_permille(j)
    }

    /// Rated torque of joint `j`, N·m (the unit of the ‰ commands is 1/1000 of it).
    pub fn rated_torque(&self, j: usize) -> f64 {
        self.machine.joint(j).map_or(0.0, |s| s.rated_torque)
    }

    /// Watches the heartbeats of `modules` (node-ID, serial; every module of the arm, links
    /// included) from `now` on: module docs, "Heartbeat watch". `timeout` is typically three
    /// producer periods.
    pub fn watch_heartbeats(&mut self, modules: &[(u8, u32)], timeout: Duration, now: Instant) {
        let list: Vec<(NodeId, u32)> = modules
            .iter()
            .filter_map(|&(n, s)| Some((NodeId::new(n)?, s)))
            .collect();
        self.machine.watch(&list, timeout, now);
        self.health = list
            .iter()
            .map(|&(n, s)| super::ModuleHealth::new(n.get(), s))
            .collect();
        if let Some(period) = self.opts.lss_probe_period {
            self.machine.probe_unconfigured(period, now);
        }
    }

    /// LSS probes sent since the last [`Self::watch_heartbeats`] (module docs, "Heartbeat
    /// watch").
    pub fn lss_probes(&self) -> u64 {
        self.machine.lss_probes()
    }

    /// What the master has heard of each watched module (heartbeat, NMT state, EMCY; bus
    /// clock), in the order given to [`Self::watch_heartbeats`]; empty before it.
    pub fn health(&self) -> &[super::ModuleHealth] {
        &self.health
    }

    /// One control period on the master's own SYNC grid (module docs): sends `tau` (N·m, one
    /// per joint), waits for the period's start `t_k`, sends SYNC, collects the TPDOs until all
    /// arrived or `t_k + T`, writes the sampled state into `out`. Validates `tau` before
    /// sending anything. Allocates nothing. For a bus in virtual time (waiting advances the
    /// simulation) and callers that let the master set the pace.
    pub fn cycle<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        tau: &[f64],
        out: &mut JointSample,
    ) -> Result<(), CyclicError> {
        self.exchange(bus, tau, out, Pace::Grid)
    }

    /// One control period paced by the caller (the real-time bus-cycle process, which sleeps
    /// until its own absolute deadlines on `CLOCK_MONOTONIC`): frames already received are
    /// handled without waiting, `tau` goes out at once, SYNC follows as soon as the torque
    /// frames can have had the bus (their worst-case bit time, so SYNC — COB-ID 0x080 — cannot
    /// overtake them in arbitration), and the TPDOs are collected until all arrived or
    /// `collect` after SYNC. The SYNC period is then the caller's period; its jitter is the
    /// caller's wake-up jitter. Allocates nothing.
    pub fn cycle_now<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        tau: &[f64],
        out: &mut JointSample,
        collect: Duration,
    ) -> Result<(), CyclicError> {
        self.exchange(bus, tau, out, Pace::Now { collect })
    }

    fn exchange<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        tau: &[f64],
        out: &mut JointSample,
        pace: Pace,
    ) -> Result<(), CyclicError> {
        let n = self.dof();
        if tau.len() != n {
            return Err(CyclicError::TorqueLength {
                expected: n,
                got: tau.len(),
            });
        }
        if out.q.len() != n || out.dq.len() != n || out.stale.len() != n || out.counts.len() != n {
            return Err(CyclicError::SampleSize {
                expected: n,
                got: out.q.len(),
            });
        }
        self.machine
            .cycle(bus.now(), tau, pace)
            .map_err(CyclicError::from_command)?;
        let bits0 = self.stats.bits;
        let frames0 = self.stats.frames_sent + self.stats.frames_received;
        let r = self.pump(bus, Until::Sampled, None);
        self.stats.last_cycle_bits = (self.stats.bits - bits0) as u32;
        self.stats.last_cycle_frames =
            (self.stats.frames_sent + self.stats.frames_received - frames0) as u32;
        let sync = r?;
        let has_velocity = self.layout == TpdoLayout::PositionVelocity;
        for j in 0..n {
            let rd = self.machine.reading(j);
            let scale = self.scale(j);
            out.counts[j] = rd.counts;
            out.q[j] = f64::from(rd.counts) * scale;
            if has_velocity {
                out.dq[j] = f64::from(rd.velocity) * scale;
            }
            out.stale[j] = !rd.fresh;
        }
        out.time = sync;
        out.has_velocity = has_velocity;
        match self.pending.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Runs the machine over `bus` until `until` (returns the SYNC time of a cycle, or the
    /// bus time a command ended at). A fault event (EMCY of a joint, heartbeat lost, reset, a
    /// joint not operational, TPDOs lost) ends a cycle with that error once the cycle is
    /// complete; during a command, heartbeat faults are kept for the next cycle. With `stop`,
    /// waits are sliced at [`STOP_SLICE`] and a set flag aborts the configuration.
    pub(super) fn pump<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        until: Until,
        mut stop: Option<StopFlag>,
    ) -> Result<Instant, CyclicError> {
        let in_cycle = until == Until::Sampled;
        let mut fault: Option<CyclicError> = None;
        loop {
            while let Some(f) = self.machine.poll_transmit() {
                bus.send(&f)?;
                if in_cycle {
                    self.stats.frames_sent += 1;
                    self.stats.bits += u64::from(frame_bits(&f, false));
                }
            }
            let mut done: Option<Result<Instant, CyclicError>> = None;
            while let Some(e) = self.machine.poll_event() {
                match (until, e) {
                    (Until::Sampled, Event::Sampled { sync }) => done = Some(Ok(sync)),
                    (Until::Done(want), Event::Done { action, error }) if action == want => {
                        done = Some(match error {
                            None => Ok(bus.now()),
                            Some(e) => Err(CyclicError::from_machine(e)),
                        });
                    }
                    (_, e) => {
                        if let Event::HeartbeatLost { node, .. } = e {
                            super::health::note_lost(&mut self.health, node);
                        }
                        if let Some(err) = self.fault(&e) {
                            // A fault ends the run: once per fault, never per healthy cycle.
                            tracing::warn!(error = %err, "cyclic: fault");
                            if in_cycle {
                                fault.get_or_insert(err);
                            } else if matches!(
                                e,
                                Event::HeartbeatLost { .. }
                                    | Event::NodeReset { .. }
                                    | Event::UnconfiguredModule
                            ) {
                                self.pending.get_or_insert(err);
                            }
                        }
                    }
                }
            }
            if let Some(d) = done {
                return match (d, fault) {
                    (Ok(_), Some(f)) => Err(f),
                    (d, _) => d,
                };
            }
            let Some(mut t) = self.machine.poll_timeout() else {
                // Nothing runs (a command on a stopped or failed machine): nothing to wait for.
                return Ok(bus.now());
            };
            if let Some(s) = stop {
                if s.is_set() {
                    stop = None;
                    self.machine.abort(bus.now());
                    continue;
                }
                t = t.min(bus.now() + STOP_SLICE);
            }
            match bus.recv(t)? {
                Some(f) => {
                    if in_cycle {
                        self.stats.frames_received += 1;
                        self.stats.bits += u64::from(frame_bits(&f, false));
                    }
                    let now = bus.now();
                    super::health::note_frame(&mut self.health, now, &f);
                    self.machine.handle_frame(now, &f);
                }
                None => self.machine.handle_timeout(bus.now()),
            }
        }
    }

    /// The error an event means for the running arm, if any.
    fn fault(&self, e: &Event) -> Option<CyclicError> {
        Some(match *e {
            Event::TpdoLost {
                node,
                serial,
                misses,
                ..
            } => CyclicError::MissedTpdos {
                node: node.get(),
                serial,
                misses,
            },
            Event::HeartbeatLost {
                node,
                serial,
                timeout,
            } => CyclicError::HeartbeatLost {
                node: node.get(),
                serial,
                silent_ms: timeout.as_millis() as u64,
                timeout_ms: timeout.as_millis() as u64,
            },
            Event::UnconfiguredModule => CyclicError::UnconfiguredModule {
                modules: self.machine.watched(),
            },
            Event::NodeReset { node, serial } => CyclicError::NodeReset {
                node: node.get(),
                serial,
            },
            Event::NodeState {
                node,
                serial,
                state,
            } => CyclicError::NodeState {
                node: node.get(),
                serial,
                state: state.code(),
            },
            Event::Emcy {
                node,
                joint: Some(j),
                emcy,
            } if emcy.error_code != 0 => CyclicError::Emcy {
                node: node.get(),
                serial: self.machine.joint(j).map_or(0, |s| s.serial),
                code: emcy.error_code,
                register: emcy.error_register,
                vendor: emcy.vendor,
            },
            _ => return None,
        })
    }

    fn command<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        action: Action,
    ) -> Result<(), CyclicError> {
        let now = bus.now();
        match action {
            Action::QuickStop => self.machine.quick_stop(now),
            Action::Enable => self.machine.enable(now),
            Action::Stop => self.machine.stop(now),
            Action::Configure => self.machine.configure(now),
        }
        if self.machine.running() != Some(action) {
            return Err(CyclicError::Bus(BusError::Protocol {
                what: "cyclic master".into(),
                detail: format!(
                    "{} refused: the master is not running (stopped, failed, or another command was interrupted)",
                    action.describe()
                ),
            }));
        }
        self.pump(bus, Until::Done(action), None).map(|_| ())
    }

    /// Safe torque without leaving the cycle: on every joint CiA 402 quick stop (controlword
    /// 0x02, transition 11) and disable voltage (0x00, transition 12: the firmware does not end
    /// a quick stop by itself, and an enabled drive without commands would fault on its
    /// deadline) — the drives disable and brake; zero torques + SYNC go out every period
    /// meanwhile. NMT stays operational, so SYNC/TPDO sampling goes on through [`Self::cycle`]
    /// (its torques are then ignored by the disabled drives). SDO exchanges: not a real-time
    /// call. Tries every joint; returns the first error. Takes at most [`STOP_BOUND`] (bus
    /// clock) whatever the modules do.
    pub fn quick_stop<B: CanBus + ?Sized>(&mut self, bus: &mut B) -> Result<(), CyclicError> {
        self.command(bus, Action::QuickStop)
    }

    /// Re-enables every drive after [`Self::quick_stop`] or a fault: disable voltage, fault
    /// reset (controlword 0x80), then shutdown → switch on → enable operation, statusword
    /// checked as in [`super::configure`]. On error every joint is disabled again
    /// (controlword 0). Takes at most `configure_per_joint` per joint, plus [`STOP_BOUND`] for
    /// disabling again after an error (bus clock), whatever the modules do.
    pub fn enable<B: CanBus + ?Sized>(&mut self, bus: &mut B) -> Result<(), CyclicError> {
        self.command(bus, Action::Enable)
    }

    /// Brings the arm to rest: zero torque (RPDOs + SYNC), CiA 402 quick stop (controlword
    /// 0x02) then disable voltage (0x00), the host heartbeat consumer off (0x1016:1 = 0), NMT
    /// pre-operational. Tries every joint even when one fails; returns the first error. Takes at
    /// most [`STOP_BOUND`] (bus clock) whatever the modules do.
    pub fn stop<B: CanBus + ?Sized>(&mut self, bus: &mut B) -> Result<(), CyclicError> {
        self.command(bus, Action::Stop)
    }

    /// The options it was configured with.
    pub fn options(&self) -> &super::CyclicOptions {
        &self.opts
    }
}
