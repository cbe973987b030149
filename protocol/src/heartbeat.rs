//! Heartbeat (CiA 301 §7.2.8.3.2): a producer sends its NMT state on 0x700 + node every period
//! (object 0x1017, ms); a consumer (object 0x1016) watches nodes and reports a missing heartbeat.

use crate::cob::{self, Cob, NodeId};
use crate::nmt::NmtState;
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;

/// Sends the node's heartbeat every `period` (disabled while `None`, like 0x1017 = 0).
#[derive(Clone, Debug)]
pub struct HeartbeatProducer {
    node: NodeId,
    period: Option<Duration>,
    next: Option<Instant>,
    out: Option<CanFrame>,
}

impl HeartbeatProducer {
    /// A producer for `node`; the first heartbeat goes out one period after `now`.
    pub fn new(node: NodeId, period: Option<Duration>, now: Instant) -> Self {
        HeartbeatProducer {
            node,
            period,
            next: period.map(|p| now + p),
            out: None,
        }
    }
    /// Change the period (0x1017 written) or the node-ID.
    pub fn configure(&mut self, node: NodeId, period: Option<Duration>, now: Instant) {
        *self = HeartbeatProducer::new(node, period, now);
    }
    /// When the next heartbeat is due.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.next
    }
    /// Queue a heartbeat with `state` if it is due; schedules the next one `period` after the due time
    /// (no drift), or after `now` if more than a period was missed.
    pub fn handle_timeout(&mut self, now: Instant, state: NmtState) {
        let (Some(due), Some(p)) = (self.next, self.period) else {
            return;
        };
        if now < due {
            return;
        }
        self.out = CanFrame::new_standard(cob::heartbeat(self.node), &[state.code()]);
        let n = due + p;
        self.next = Some(if n <= now { now + p } else { n });
    }
    /// The heartbeat frame, once per period.
    #[must_use]
    pub fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.out.take()
    }
}

/// What a consumer reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum HeartbeatEvent {
    /// A watched node sent a boot-up message.
    BootUp(NodeId),
    /// A watched node's state changed (first heartbeat included).
    State(NodeId, NmtState),
    /// No heartbeat within the node's consumer time. Reported once until the node is heard again.
    Timeout(NodeId),
}

#[derive(Clone, Copy, Debug)]
struct Watch {
    node: NodeId,
    timeout: Duration,
    deadline: Option<Instant>,
    state: Option<NmtState>,
}

/// Watches up to `N` nodes. Up to 16 events are queued; when full, newer events are dropped.
#[derive(Clone, Debug)]
pub struct HeartbeatConsumer<const N: usize> {
    watches: heapless::Vec<Watch, N>,
    events: heapless::Deque<HeartbeatEvent, 16>,
}

impl<const N: usize> Default for HeartbeatConsumer<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> HeartbeatConsumer<N> {
    /// Watching nobody.
    pub fn new() -> Self {
        HeartbeatConsumer {
            watches: heapless::Vec::new(),
            events: heapless::Deque::new(),
        }
    }

    /// Watch `node` with consumer time `timeout`; the timer starts at its first heartbeat.
    /// `Err(node)` if `N` nodes are already watched.
    pub fn watch(&mut self, node: NodeId, timeout: Duration) -> Result<(), NodeId> {
        if let Some(w) = self.watches.iter_mut().find(|w| w.node == node) {
            w.timeout = timeout;
            return Ok(());
        }
        self.watches
            .push(Watch {
                node,
                timeout,
                deadline: None,
                state: None,
            })
            .map_err(|w| w.node)
    }

    /// As [`Self::watch`], but the timer starts at `now`: a node that never sends a heartbeat is
    /// reported [`HeartbeatEvent::Timeout`] at `now + timeout` (a master watching modules it
    /// knows are there, e.g. the running arm).
    pub fn watch_from(
        &mut self,
        node: NodeId,
        timeout: Duration,
        now: Instant,
    ) -> Result<(), NodeId> {
        self.watch(node, timeout)?;
        if let Some(w) = self.watches.iter_mut().find(|w| w.node == node) {
            w.deadline = Some(now + timeout);
        }
        Ok(())
    }

    /// Stops watching every node and drops queued events.
    pub fn clear(&mut self) {
        self.watches.clear();
        self.events.clear();
    }

    /// Last state heard from `node`.
    pub fn state(&self, node: NodeId) -> Option<NmtState> {
        self.watches
            .iter()
            .find(|w| w.node == node)
            .and_then(|w| w.state)
    }

    fn push(&mut self, e: HeartbeatEvent) {
        let _ = self.events.push_back(e);
    }

    /// Process a frame (only heartbeats of watched nodes matter).
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame) {
        let Some(Cob::Heartbeat(node)) = frame.cob_id().map(Cob::classify) else {
            return;
        };
        let [b] = frame.payload() else { return };
        let Some(state) = NmtState::from_code(*b) else {
            return;
        };
        let Some(i) = self.watches.iter().position(|w| w.node == node) else {
            return;
        };
        let w = &mut self.watches[i];
        w.deadline = Some(now + w.timeout);
        let old = w.state.replace(state);
        if state == NmtState::Initialising {
            self.push(HeartbeatEvent::BootUp(node));
        } else if old != Some(state) {
            self.push(HeartbeatEvent::State(node, state));
        }
    }

    /// Earliest consumer deadline.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.watches.iter().filter_map(|w| w.deadline).min()
    }

    /// Report every node whose deadline has passed.
    pub fn handle_timeout(&mut self, now: Instant) {
        for i in 0..self.watches.len() {
            let w = &mut self.watches[i];
            if w.deadline.is_some_and(|d| now >= d) {
                w.deadline = None;
                w.state = None;
                let node = w.node;
                self.push(HeartbeatEvent::Timeout(node));
            }
        }
    }

    /// Next event.
    #[must_use]
    pub fn poll_event(&mut self) -> Option<HeartbeatEvent> {
        self.events.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn producer_period_without_drift() {
        let n = NodeId::new(2).unwrap();
        let mut p = HeartbeatProducer::new(n, Some(Duration::from_millis(100)), Instant::ZERO);
        assert_eq!(p.poll_timeout(), Some(Instant::from_millis(100)));
        p.handle_timeout(Instant::from_millis(99), NmtState::Operational);
        assert!(p.poll_transmit().is_none());
        p.handle_timeout(Instant::from_millis(103), NmtState::Operational);
        let f = p.poll_transmit().unwrap();
        assert_eq!((f.cob_id(), f.payload()), (Some(0x702), &[0x05u8][..]));
        assert_eq!(p.poll_timeout(), Some(Instant::from_millis(200)));
        let mut off = HeartbeatProducer::new(n, None, Instant::ZERO);
        assert_eq!(off.poll_timeout(), None);
        off.handle_timeout(Instant::from_millis(1000), NmtState::Operational);
        assert!(off.poll_transmit().is_none());
    }

    #[test]
    fn consumer_timeout_and_states() {
        let a = NodeId::new(1).unwrap();
        let b = NodeId::new(2).unwrap();
        let mut c = HeartbeatConsumer::<2>::new();
        c.watch(a, Duration::from_millis(150)).unwrap();
        c.watch(b, Duration::from_millis(150)).unwrap();
        assert_eq!(
            c.watch(NodeId::new(3).unwrap(), Duration::from_millis(1)),
            Err(NodeId::new(3).unwrap())
        );
        let hb = |id: u16, s: u8| CanFrame::new_standard(0x700 + id, &[s]).unwrap();
        c.handle_frame(Instant::ZERO, &hb(1, 0x00));
        assert_eq!(c.poll_event(), Some(HeartbeatEvent::BootUp(a)));
        c.handle_frame(Instant::from_millis(100), &hb(1, 0x7F));
        assert_eq!(
            c.poll_event(),
            Some(HeartbeatEvent::State(a, NmtState::PreOperational))
        );
        c.handle_frame(Instant::from_millis(120), &hb(2, 0x05));
        c.handle_frame(Instant::from_millis(200), &hb(1, 0x7F));
        assert_eq!(
            c.poll_event(),
            Some(HeartbeatEvent::State(b, NmtState::Operational))
        );
        assert_eq!(c.poll_event(), None, "same state is no event");
        assert_eq!(c.poll_timeout(), Some(Instant::from_millis(270)));
        c.handle_timeout(Instant::from_millis(270));
        assert_eq!(c.poll_event(), Some(HeartbeatEvent::Timeout(b)));
        assert_eq!(c.poll_event(), None);
        assert_eq!(c.state(a), Some(NmtState::PreOperational));
        assert_eq!(c.state(b), None);
    }

    #[test]
    fn watch_from_reports_a_node_never_heard() {
        let a = NodeId::new(1).unwrap();
        let mut c = HeartbeatConsumer::<1>::new();
        c.watch_from(a, Duration::from_millis(300), Instant::from_millis(1_000))
            .unwrap();
        assert_eq!(c.poll_timeout(), Some(Instant::from_millis(1_300)));
        c.handle_timeout(Instant::from_millis(1_299));
        assert_eq!(c.poll_event(), None);
        c.handle_timeout(Instant::from_millis(1_300));
        assert_eq!(c.poll_event(), Some(HeartbeatEvent::Timeout(a)));
        c.clear();
        assert_eq!(c.poll_timeout(), None);
    }
}
