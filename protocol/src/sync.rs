//! SYNC (CiA 301 §7.2.5): a producer broadcasts on COB-ID 0x080 every communication cycle period
//! (object 0x1006, µs), with an optional 1-byte counter 1..=overflow (object 0x1019, 2..=240).

use crate::cob;
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;

/// The SYNC producer.
#[derive(Clone, Debug)]
pub struct SyncProducer {
    period: Duration,
    overflow: u8,
    counter: u8,
    next: Instant,
    out: Option<CanFrame>,
}

impl SyncProducer {
    /// First SYNC at `start`, then every `period`. `counter_overflow` 0 sends 0-byte SYNCs; 2..=240 adds
    /// a counter that runs 1..=overflow (other values are clamped into 2..=240).
    pub fn new(start: Instant, period: Duration, counter_overflow: u8) -> Self {
        let overflow = match counter_overflow {
            0 => 0,
            n => n.clamp(2, 240),
        };
        SyncProducer {
            period,
            overflow,
            counter: 1,
            next: start,
            out: None,
        }
    }
    /// When the next SYNC is due.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        Some(self.next)
    }
    /// Moves the next SYNC to `at` (a master that places each SYNC itself, e.g. after the
    /// torque frames of its cycle); the period then runs on from there.
    pub fn reschedule(&mut self, at: Instant) {
        self.next = at;
    }
    /// The communication cycle period.
    pub fn period(&self) -> Duration {
        self.period
    }
    /// Queue a SYNC if due. Missed periods are skipped, not sent in a burst.
    pub fn handle_timeout(&mut self, now: Instant) {
        if now < self.next {
            return;
        }
        self.out = if self.overflow == 0 {
            CanFrame::new_standard(cob::SYNC, &[])
        } else {
            let c = self.counter;
            self.counter = if c >= self.overflow { 1 } else { c + 1 };
            CanFrame::new_standard(cob::SYNC, &[c])
        };
        self.next += self.period;
        if self.next <= now {
            self.next = now + self.period;
        }
    }
    /// The SYNC frame.
    #[must_use]
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.out.take()
    }
}

/// If `frame` is a SYNC on `cob_id` (normally 0x080): `Some(counter)` (`None` counter for 0 bytes).
pub fn parse(frame: &CanFrame, cob_id: u16) -> Option<Option<u8>> {
    if frame.cob_id() != Some(cob_id) {
        return None;
    }
    match frame.payload() {
        [] => Some(None),
        [c] => Some(Some(*c)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counter_wraps() {
        let mut s = SyncProducer::new(Instant::ZERO, Duration::from_millis(1), 3);
        let mut got = [0u8; 5];
        for (k, g) in got.iter_mut().enumerate() {
            s.handle_timeout(Instant::from_millis(k as u64));
            let f = s.poll_transmit().unwrap();
            assert_eq!(f.cob_id(), Some(0x080));
            *g = parse(&f, 0x080).unwrap().unwrap();
        }
        assert_eq!(got, [1, 2, 3, 1, 2]);
        let mut z = SyncProducer::new(Instant::ZERO, Duration::from_millis(1), 0);
        z.handle_timeout(Instant::ZERO);
        assert_eq!(z.poll_transmit().unwrap().payload(), &[] as &[u8]);
        z.handle_timeout(Instant::from_micros(500));
        assert!(z.poll_transmit().is_none());
    }

    #[test]
    fn reschedule_moves_the_next_sync() {
        let mut s = SyncProducer::new(Instant::ZERO, Duration::from_millis(2), 0);
        s.reschedule(Instant::from_micros(2_700));
        assert_eq!(s.poll_timeout(), Some(Instant::from_micros(2_700)));
        s.handle_timeout(Instant::from_micros(2_000));
        assert!(s.poll_transmit().is_none(), "not due before the new time");
        s.handle_timeout(Instant::from_micros(2_700));
        assert!(s.poll_transmit().is_some());
        assert_eq!(s.poll_timeout(), Some(Instant::from_micros(4_700)));
    }
}
