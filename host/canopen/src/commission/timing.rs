//! Timing that holds on a real bus: the clock the commissioning pump gives the sans-IO master.
//!
//! The master (`protocol::master`) decides "no answer" when a window passes on the clock it is
//! given. On the simulated bus that clock is exact virtual time. On a real bus three things
//! stretch the time between handing a probe out and a possible answer, and none of them is
//! silence:
//!
//! * **the probe is not on the wire yet** (queued in the kernel or adapter, or losing
//!   arbitration on a busy bus): on a bus that reports the echo of our own frames
//!   ([`CanBus::echoes`](crate::bus::CanBus::echoes): SocketCAN's `CAN_RAW_RECV_OWN_MSGS`,
//!   socketcand with `< ownframes >`), the master's clock stands still from handing a frame out
//!   until its echo — every window is counted from the echo. A frame not echoed within
//!   [`ECHO_BOUND`] is a busy bus ([`WireTiming::echo_overdue`]);
//! * **the host slept longer than asked** (a loaded machine): frames the kernel received in time
//!   are read before a timeout is given (the backends read what is queued even past the
//!   deadline), and after an oversleep of more than [`OVERSLEEP`] the answerer — on a loaded
//!   machine it may have been starved as well — gets a grace as long as the oversleep (at most
//!   [`MAX_GRACE`]) before silence is concluded;
//! * **answers are slow** (a USB adapter's latency, an emulated guest): every answer to a
//!   request of ours is a latency sample (echo of the request → answer), and a timeout waits
//!   until twice the largest latency seen in this run has passed since the echo of every
//!   request still unanswered.
//!
//! While a timeout is held back, the master's clock stands still; when it is given, the master
//! sees exactly its own deadline. Frames are given to the master at the time they were on the
//! bus (kernel timestamps), mapped onto its clock. The master never knows: timing lives here,
//! in the pump, and `protocol::master` stays the same on every bus.
//!
//! [`Diagnosis`] keeps what a failure message needs to tell silence (probe on the wire, nobody
//! answered within the window counted from its echo), late answers (how late) and a busy bus
//! apart.

use std::collections::VecDeque;
use std::fmt;

use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

/// Longest wait for the echo of a frame before the bus counts as busy: at 1 Mbit/s, 4 000
/// frames of higher priority.
pub const ECHO_BOUND: Duration = Duration::from_millis(500);
/// A wake-up later than asked by more than this counts as an oversleep of the host.
pub const OVERSLEEP: Duration = Duration::from_millis(2);
/// Longest grace after an oversleep, and longest hold for slow answers.
pub const MAX_GRACE: Duration = Duration::from_millis(500);
/// Frames whose echo may be outstanding at once (more: the oldest are forgotten).
const PENDING: usize = 256;
/// Late answers kept for the diagnosis (all are counted).
const LATE_KEPT: usize = 4;

/// A late answer: it came after the window of its request had passed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LateAnswer {
    /// The answer's COB-ID (0x7E4: LSS, 0x581..: SDO of node id − 0x580).
    pub id: u16,
    /// How long after the request's echo (or hand-out, without echo) it came, µs.
    pub after_request_us: u64,
    /// By how much it missed the request's window, µs.
    pub late_by_us: u64,
}

/// The last probe nobody answered before a window was given to the master.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Silence {
    /// The probe's COB-ID (0x7E5: LSS, 0x601..: SDO).
    pub probe_id: u16,
    /// The probe's first data byte (LSS command specifier, SDO command byte).
    pub command: u8,
    /// When it was on the wire (echo) or handed out (no echo), bus clock.
    pub at: Instant,
    /// `true`: `at` is its echo.
    pub echoed: bool,
    /// How long the bus was watched after `at` before the master was told, µs.
    pub watched_us: u64,
}

/// What the pump saw of the bus's timing, for failure messages.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Diagnosis {
    /// The bus reported echoes (windows counted from them).
    pub echoes: bool,
    /// Answers that came after their window (the first [`LATE_KEPT`]).
    pub late: Vec<LateAnswer>,
    /// All late answers.
    pub late_count: u64,
    /// Longest wait of one of our frames for its echo, µs.
    pub max_echo_wait_us: u64,
    /// Oversleeps of the host (wake-ups more than [`OVERSLEEP`] late) and the longest, µs.
    pub oversleeps: u64,
    /// The longest oversleep, µs.
    pub max_oversleep_us: u64,
    /// The largest answer latency seen (request echo → answer), µs.
    pub max_latency_us: u64,
    /// The last unanswered probe when a window ended.
    pub silence: Option<Silence>,
}

impl Diagnosis {
    /// Whether there is anything to say beyond "silence on an exact bus".
    pub fn is_informative(&self) -> bool {
        self.echoes || self.late_count > 0 || self.oversleeps > 0
    }
}

fn ms(us: u64) -> f64 {
    us as f64 / 1000.0
}

fn probe_name(id: u16, cmd: u8) -> String {
    match id {
        0x7E5 => match cmd {
            0x11 => "LSS configure node-ID".into(),
            0x04 => "LSS switch state global".into(),
            c => format!("LSS command {c:#04x}"),
        },
        0x601..=0x67F => format!("SDO request to node {}", id - 0x600),
        i => format!("frame {i:#05x}"),
    }
}

impl fmt::Display for Diagnosis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts: Vec<String> = Vec::new();
        if let Some(l) = self.late.last() {
            parts.push(format!(
                "late answers, not silence: {} answer(s) came after their window (last: {:#05x}, {:.1} ms after its request{}, {:.1} ms after the window)",
                self.late_count,
                l.id,
                ms(l.after_request_us),
                if self.echoes { "'s echo" } else { "" },
                ms(l.late_by_us)
            ));
        }
        if self.max_echo_wait_us >= 10_000 {
            parts.push(format!(
                "busy bus: our frames waited up to {:.1} ms for the wire (echo)",
                ms(self.max_echo_wait_us)
            ));
        }
        if self.oversleeps > 0 {
            parts.push(format!(
                "loaded host: woke up late {} time(s), up to {:.1} ms",
                self.oversleeps,
                ms(self.max_oversleep_us)
            ));
        }
        match self.silence {
            Some(s) if s.echoed => parts.push(format!(
                "silence: the last probe ({}) was on the wire (echo at {:.1} ms) and nobody answered within {:.1} ms counted from its echo",
                probe_name(s.probe_id, s.command),
                ms(s.at.as_micros()),
                ms(s.watched_us)
            )),
            Some(s) => parts.push(format!(
                "silence: nobody answered the last probe ({}) within {:.1} ms of handing it out (this bus reports no echo: it may not have been on the wire)",
                probe_name(s.probe_id, s.command),
                ms(s.watched_us)
            )),
            None => {}
        }
        if self.max_latency_us > 0 {
            parts.push(format!(
                "answers took up to {:.1} ms",
                ms(self.max_latency_us)
            ));
        }
        f.write_str(&parts.join("; "))
    }
}

#[derive(Clone, Copy, Debug)]
struct Request {
    /// The COB-ID its answer comes on.
    answer_id: u16,
    id: u16,
    command: u8,
    /// Handed out (bus clock).
    sent: Instant,
    /// Its echo, if seen.
    echo: Option<Instant>,
    /// The window the master gives it, µs.
    window_us: u64,
    /// A timeout was given to the master after the window had passed.
    window_passed: bool,
}

impl Request {
    fn reference(&self) -> Instant {
        self.echo.unwrap_or(self.sent)
    }
}

/// The answer COB-ID of a request we send, if it expects one.
fn answer_id(f: &CanFrame) -> Option<u16> {
    let id = f.cob_id()?;
    match id {
        0x7E5 if !f.payload().is_empty() && f.payload()[0] != 0x04 => Some(0x7E4),
        0x601..=0x67F => Some(id - 0x80),
        _ => None,
    }
}

/// The master's clock over a real bus (see the module docs). Sans-IO: every method takes the
/// bus time.
#[derive(Debug)]
pub struct WireTiming {
    echoes: bool,
    /// Bus time not counted on the master's clock, µs.
    excused_us: u64,
    /// Our oldest frame without echo was handed out then (the master's clock stands still).
    echo_wait_since: Option<Instant>,
    /// A timeout held back since `.0` (the master's deadline, bus clock) until `.1`.
    hold: Option<(Instant, Instant)>,
    pending: VecDeque<(CanFrame, Instant)>,
    requests: Vec<Request>,
    /// The end of the grace after the last oversleep.
    grace_until: Option<Instant>,
    last_master: Instant,
    lss_window_us: u64,
    sdo_window_us: u64,
    /// What was seen.
    pub diag: Diagnosis,
}

impl WireTiming {
    /// Timing for a bus that reports echoes (`echoes`) or not; `lss_window` and `sdo_window`
    /// are the master's windows (for telling late answers).
    pub fn new(echoes: bool, lss_window: Duration, sdo_window: Duration) -> Self {
        WireTiming {
            echoes,
            excused_us: 0,
            echo_wait_since: None,
            hold: None,
            pending: VecDeque::with_capacity(PENDING),
            requests: Vec::with_capacity(16),
            grace_until: None,
            last_master: Instant::ZERO,
            lss_window_us: micros(lss_window),
            sdo_window_us: micros(sdo_window),
            diag: Diagnosis {
                echoes,
                ..Diagnosis::default()
            },
        }
    }

    /// The master's clock at bus time `bus` (monotonic; stands still while a frame waits for its
    /// echo or a timeout is held).
    pub fn master_time(&mut self, bus: Instant) -> Instant {
        let mut us = bus.as_micros().saturating_sub(self.excused_us);
        if let Some(since) = self.stopped_since() {
            us = us.min(since.as_micros().saturating_sub(self.excused_us));
        }
        let t = Instant::from_micros(us).max(self.last_master);
        self.last_master = t;
        t
    }

    fn stopped_since(&self) -> Option<Instant> {
        match (self.echo_wait_since, self.hold) {
            (Some(a), Some((b, _))) => Some(a.min(b)),
            (Some(a), None) => Some(a),
            (None, Some((b, _))) => Some(b),
            (None, None) => None,
        }
    }

    /// The bus time at which the master's deadline `master_deadline` falls due; `None` while
    /// its clock stands still for an echo (only the echo or [`WireTiming::echo_overdue`] ends
    /// that). During a hold: the hold's end.
    pub fn bus_deadline(&self, master_deadline: Instant) -> Option<Instant> {
        if self.echo_wait_since.is_some() {
            return None;
        }
        if let Some((_, until)) = self.hold {
            return Some(until);
        }
        Some(master_deadline + Duration::from_micros(self.excused_us))
    }

    fn resume(&mut self, since: Instant, at: Instant) {
        self.excused_us += (at - since).as_micros() as u64;
    }

    /// A frame was handed to the bus at `bus`.
    pub fn on_sent(&mut self, f: &CanFrame, bus: Instant) {
        if self.echoes {
            if self.pending.len() == PENDING {
                self.pending.pop_front();
            }
            self.pending.push_back((*f, bus));
            if self.echo_wait_since.is_none() {
                // The master's clock stops now: the part of the hold before counts as waited.
                self.end_hold(bus);
                self.echo_wait_since = Some(bus);
            }
        }
        if let Some(answer) = answer_id(f) {
            let id = f.cob_id().unwrap_or(0);
            let window_us = if id == 0x7E5 {
                self.lss_window_us
            } else {
                self.sdo_window_us
            };
            self.requests.retain(|r| r.answer_id != answer);
            self.requests.push(Request {
                answer_id: answer,
                id,
                command: f.payload().first().copied().unwrap_or(0),
                sent: bus,
                echo: None,
                window_us,
                window_passed: false,
            });
        }
    }

    fn end_hold(&mut self, bus: Instant) {
        if let Some((since, _)) = self.hold.take() {
            self.resume(since, bus);
        }
    }

    /// The echo of one of our frames, on the bus at `at`.
    pub fn on_echo(&mut self, f: &CanFrame, at: Instant) {
        let Some(i) = self.pending.iter().position(|(p, _)| p == f) else {
            return; // not ours any more (forgotten) or a duplicate
        };
        let sent = self.pending[i].1;
        self.pending.remove(i);
        self.diag.max_echo_wait_us = self.diag.max_echo_wait_us.max(micros(at - sent));
        if let Some(answer) = answer_id(f)
            && let Some(r) = self
                .requests
                .iter_mut()
                .find(|r| r.answer_id == answer && r.echo.is_none())
        {
            r.echo = Some(at.max(r.sent));
        }
        // The clock stands still while any frame of ours waits for the wire.
        if let Some(since) = self.echo_wait_since
            && self.pending.is_empty()
        {
            self.echo_wait_since = None;
            self.resume(since, at.max(since));
        }
    }

    /// A frame of another node, on the bus at `at`: its time on the master's clock.
    pub fn on_frame(&mut self, f: &CanFrame, at: Instant) -> Instant {
        if let Some(id) = f.cob_id()
            && let Some(i) = self.requests.iter().position(|r| r.answer_id == id)
        {
            let r = self.requests.swap_remove(i);
            let latency = micros(at - r.reference());
            self.diag.max_latency_us = self.diag.max_latency_us.max(latency);
            if r.window_passed && latency > r.window_us {
                self.diag.late_count += 1;
                let late = LateAnswer {
                    id,
                    after_request_us: latency,
                    late_by_us: latency - r.window_us,
                };
                if self.diag.late.len() < LATE_KEPT {
                    self.diag.late.push(late);
                } else if let Some(last) = self.diag.late.last_mut() {
                    *last = late;
                }
            }
            if self.hold.is_some() {
                // An answer ends the hold: the master decides again.
                self.end_hold(at);
            }
        }
        self.master_time(at)
    }

    /// Our oldest frame still without echo and how long it has waited, if longer than
    /// [`ECHO_BOUND`]: the bus is busy (or nobody acknowledges).
    pub fn echo_overdue(&self, bus: Instant) -> Option<(CanFrame, Duration)> {
        let &(f, sent) = self.pending.front()?;
        let waited = bus - sent;
        (self.echo_wait_since.is_some() && waited > ECHO_BOUND).then_some((f, waited))
    }

    /// Time to hold answers back for: twice the largest latency seen.
    fn allowance(&self) -> Duration {
        Duration::from_micros(self.diag.max_latency_us.saturating_mul(2)).min(MAX_GRACE)
    }

    /// The pump asked to wake at `asked` (bus clock) for a master deadline and woke at `woke`
    /// with nothing received. `Some(t)`: hold the timeout until bus time `t` (wait for frames
    /// meanwhile; the master's clock stands still); `None`: give the master its timeout now.
    pub fn before_timeout(&mut self, asked: Instant, woke: Instant) -> Option<Instant> {
        let over = woke - asked;
        if over > OVERSLEEP && self.hold.is_none() {
            self.diag.oversleeps += 1;
            self.diag.max_oversleep_us = self.diag.max_oversleep_us.max(micros(over));
            let g = woke + over.max(self.allowance()).min(MAX_GRACE);
            self.grace_until = Some(self.grace_until.map_or(g, |t| t.max(g)));
        }
        let allowance = self.allowance();
        let mut until = self.grace_until.filter(|&t| t > woke);
        if !allowance.is_zero() {
            for r in &self.requests {
                let t = r.reference() + allowance;
                if t > woke {
                    until = Some(until.map_or(t, |u| u.max(t)));
                }
            }
        }
        if let Some(t) = until {
            if self.hold.is_none() {
                self.hold = Some((asked.min(woke), t));
            } else if let Some(h) = self.hold.as_mut() {
                h.1 = h.1.max(t);
            }
            return Some(t);
        }
        self.end_hold(woke);
        // The master is told now: every request whose window passed is judged.
        let mut silent: Option<Silence> = None;
        for r in &mut self.requests {
            let watched = micros(woke - r.reference());
            if watched >= r.window_us {
                r.window_passed = true;
            }
            if silent.is_none_or(|s| r.reference() > s.at) {
                silent = Some(Silence {
                    probe_id: r.id,
                    command: r.command,
                    at: r.reference(),
                    echoed: r.echo.is_some(),
                    watched_us: watched,
                });
            }
        }
        if silent.is_some() {
            self.diag.silence = silent;
        }
        None
    }
}

fn micros(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_can::{Frame, StandardId};

    fn frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(StandardId::new(id).unwrap(), data).unwrap()
    }
    fn t(ms: u64) -> Instant {
        Instant::from_millis(ms)
    }
    const W: Duration = Duration::from_millis(10);

    fn configure(k: u8) -> CanFrame {
        frame(0x7E5, &[0x11, k, 0, 0, 0, 0, 0, 0])
    }

    /// The master's window is counted from the echo: a probe that waited 50 ms for the wire
    /// and was answered 5 ms after its echo is in time, on the master's clock.
    #[test]
    fn windows_count_from_the_echo() {
        let mut w = WireTiming::new(true, W, W);
        let probe = configure(1);
        assert_eq!(w.master_time(t(100)), t(100));
        w.on_sent(&probe, t(100));
        // The master's deadline (100 + 10 ms) does not fall due while the echo is missing.
        assert_eq!(w.bus_deadline(t(110)), None);
        assert_eq!(w.master_time(t(140)), t(100));
        w.on_echo(&probe, t(150));
        assert_eq!(w.master_time(t(150)), t(100));
        assert_eq!(w.bus_deadline(t(110)), Some(t(160)));
        let at = w.on_frame(&frame(0x7E4, &[0x11, 0, 1, 0, 0, 0, 0, 0]), t(155));
        assert_eq!(at, t(105), "5 ms after the echo on the master's clock");
        assert_eq!(w.diag.max_echo_wait_us, 50_000);
        assert_eq!(w.diag.max_latency_us, 5_000);
    }

    /// Without echo the master's clock is the bus clock (today's behaviour).
    #[test]
    fn without_echo_the_clock_is_the_bus_clock() {
        let mut w = WireTiming::new(false, W, W);
        w.on_sent(&configure(1), t(100));
        assert_eq!(w.bus_deadline(t(110)), Some(t(110)));
        assert_eq!(w.master_time(t(140)), t(140));
        assert_eq!(w.before_timeout(t(110), t(110)), None);
        let s = w.diag.silence.expect("a silent probe");
        assert!(!s.echoed && s.watched_us == 10_000, "{s:?}");
        assert!(w.diag.to_string().contains("reports no echo"), "{}", w.diag);
    }

    /// After answers that took 30 ms, a silence decision waits 60 ms from the echo, and an
    /// answer within that hold is given to the master before its deadline passes.
    #[test]
    fn slow_answers_widen_the_window() {
        let mut w = WireTiming::new(true, W, W);
        let p1 = configure(1);
        w.on_sent(&p1, t(0));
        w.on_echo(&p1, t(0));
        w.on_frame(&frame(0x7E4, &[0x11, 0, 1]), t(30));
        let p2 = configure(2);
        w.on_sent(&p2, t(40));
        w.on_echo(&p2, t(40));
        let asked = w.bus_deadline(t(50)).unwrap();
        assert_eq!(asked, t(50));
        assert_eq!(w.before_timeout(asked, t(50)), Some(t(100)));
        assert_eq!(
            w.master_time(t(70)),
            t(50),
            "the clock stands at the deadline"
        );
        let at = w.on_frame(&frame(0x7E4, &[0x11, 0, 2]), t(75));
        assert_eq!(at, t(50), "in time for the master");
        assert_eq!(w.diag.late_count, 0);
    }

    /// An answer after the window was given is reported as late, by how much.
    #[test]
    fn late_answers_are_reported_with_how_late() {
        let mut w = WireTiming::new(true, W, W);
        let p = configure(1);
        w.on_sent(&p, t(0));
        w.on_echo(&p, t(1));
        assert_eq!(w.before_timeout(t(11), t(11)), None);
        w.on_frame(&frame(0x7E4, &[0x11, 0, 1]), t(38));
        assert_eq!(w.diag.late_count, 1);
        assert_eq!(
            w.diag.late[0],
            LateAnswer {
                id: 0x7E4,
                after_request_us: 37_000,
                late_by_us: 27_000
            }
        );
        let text = w.diag.to_string();
        assert!(text.contains("late answers, not silence"), "{text}");
        assert!(text.contains("27.0 ms after the window"), "{text}");
    }

    /// A host that overslept 40 ms gives the answerer 40 ms more before silence.
    #[test]
    fn an_oversleep_is_not_counted_as_silence() {
        let mut w = WireTiming::new(true, W, W);
        let p = configure(1);
        w.on_sent(&p, t(0));
        w.on_echo(&p, t(0));
        assert_eq!(w.before_timeout(t(10), t(50)), Some(t(90)));
        assert_eq!(w.diag.oversleeps, 1);
        // Nothing came: the master is told at the end of the grace.
        assert_eq!(w.before_timeout(t(90), t(90)), None);
        let s = w.diag.silence.unwrap();
        assert!(s.echoed && s.watched_us == 90_000, "{s:?}");
        assert!(w.diag.to_string().contains("was on the wire"), "{}", w.diag);
    }

    /// A frame that never echoes is a busy bus after the bound.
    #[test]
    fn a_missing_echo_is_a_busy_bus() {
        let mut w = WireTiming::new(true, W, W);
        let p = configure(1);
        w.on_sent(&p, t(0));
        assert!(w.echo_overdue(t(400)).is_none());
        let (f, waited) = w.echo_overdue(t(600)).expect("overdue");
        assert_eq!(f, p);
        assert_eq!(waited, Duration::from_millis(600));
    }
}
