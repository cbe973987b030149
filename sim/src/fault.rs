//! Injected bus faults, per node, drawn from one seeded stream.
//!
//! Every decision the bus asks for ("is this frame lost at node 3?", "is this transmission of
//! node 1 corrupted?") goes through [`FaultInjector`]. Counted faults (`*_next`) are exact and
//! consume no randomness; probabilistic faults draw from a [`SimRng`] only when their probability
//! is non-zero, so adding a fault to one node does not shift the random stream of a run that has
//! none. Disconnection and bus-off are states of the bus itself ([`crate::bus::SimBus::set_connected`],
//! [`crate::bus::SimBus::force_bus_off`]).

use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use crate::bus::NodeHandle;
use crate::rng::SimRng;

/// Restricts a fault to frames whose raw identifier matches: `raw_id & mask == id & mask`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IdFilter {
    /// Identifier bits to compare.
    pub id: u32,
    /// Which bits of the identifier matter (`0x7FF` = exact standard id).
    pub mask: u32,
}

impl IdFilter {
    /// Matches exactly one raw identifier.
    pub const fn exact(id: u32) -> Self {
        IdFilter {
            id,
            mask: 0x1FFF_FFFF,
        }
    }

    /// Does `frame` match?
    pub fn matches(&self, frame: &CanFrame) -> bool {
        frame.raw_id() & self.mask == self.id & self.mask
    }
}

/// The faults configured for one node. All default to "none".
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeFaults {
    /// Drop exactly this many of the next matching frames this node would receive (counted
    /// before `rx_drop_probability` is consulted). The frame is lost at this node only: the
    /// bus saw a valid frame (the transmitter got its ACK from the others).
    pub rx_drop_next: u32,
    /// Each matching received frame is dropped at this node with this probability, in [0, 1].
    pub rx_drop_probability: f64,
    /// Corrupt exactly this many of the next matching transmissions of this node: the frame is
    /// destroyed by an error frame and retransmitted (transmit error counter +8).
    pub tx_corrupt_next: u32,
    /// Each matching transmission of this node is corrupted with this probability, in [0, 1].
    pub tx_corrupt_probability: f64,
    /// Duplicate exactly this many of the next matching successful transmissions of this node
    /// (counted before `tx_duplicate_probability`): every receiver accepts the frame, but the
    /// transmitter sees an error in the last bit of the end of frame and sends it again — the
    /// classic CAN duplicate (ISO 11898-1: receivers accept a frame at the last-but-one EOF bit).
    pub tx_duplicate_next: u32,
    /// Each matching successful transmission of this node is duplicated with this probability,
    /// in [0, 1] (the copy may be duplicated again).
    pub tx_duplicate_probability: f64,
    /// Only frames matching this filter are affected; `None` = all frames.
    pub filter: Option<IdFilter>,
}

/// Counts of faults that actually fired, for assertions and reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultCounts {
    /// Frames dropped on reception.
    pub rx_dropped: u64,
    /// Transmissions corrupted (error frames caused).
    pub tx_corrupted: u64,
    /// Successful transmissions that are sent again (duplicates delivered).
    pub tx_duplicated: u64,
}

/// Seeded fault decisions for every node of one bus.
#[derive(Clone, Debug)]
pub struct FaultInjector {
    rng: SimRng,
    nodes: Vec<NodeFaults>,
    counts: FaultCounts,
}

impl FaultInjector {
    /// No faults configured; decisions drawn from `rng` once some are.
    pub fn new(rng: SimRng) -> Self {
        FaultInjector {
            rng,
            nodes: Vec::new(),
            counts: FaultCounts::default(),
        }
    }

    /// The fault configuration of `node` (created empty on first access).
    pub fn node(&mut self, node: NodeHandle) -> &mut NodeFaults {
        let i = node.index();
        if self.nodes.len() <= i {
            self.nodes.resize(i + 1, NodeFaults::default());
        }
        &mut self.nodes[i]
    }

    /// Removes every configured fault (counts are kept).
    pub fn clear(&mut self) {
        self.nodes.clear();
    }

    /// Faults that fired so far.
    pub fn counts(&self) -> FaultCounts {
        self.counts
    }

    /// Decides whether `frame`, valid on the bus, is lost at receiving node `node`.
    pub(crate) fn drop_on_rx(&mut self, node: NodeHandle, frame: &CanFrame) -> bool {
        let Some(f) = self.nodes.get_mut(node.index()) else {
            return false;
        };
        if f.filter.is_some_and(|flt| !flt.matches(frame)) {
            return false;
        }
        let hit = if f.rx_drop_next > 0 {
            f.rx_drop_next -= 1;
            true
        } else {
            f.rx_drop_probability > 0.0 && self.rng.chance(f.rx_drop_probability)
        };
        if hit {
            self.counts.rx_dropped += 1;
        }
        hit
    }

    /// Decides whether the transmission of `frame` by `node` that starts now is corrupted.
    pub(crate) fn corrupt_on_tx(&mut self, node: NodeHandle, frame: &CanFrame) -> bool {
        let Some(f) = self.nodes.get_mut(node.index()) else {
            return false;
        };
        if f.filter.is_some_and(|flt| !flt.matches(frame)) {
            return false;
        }
        let hit = if f.tx_corrupt_next > 0 {
            f.tx_corrupt_next -= 1;
            true
        } else {
            f.tx_corrupt_probability > 0.0 && self.rng.chance(f.tx_corrupt_probability)
        };
        if hit {
            self.counts.tx_corrupted += 1;
        }
        hit
    }

    /// Decides whether the successful transmission of `frame` by `node` that ends now is
    /// repeated (the receivers got it; the transmitter retransmits it).
    pub(crate) fn duplicate_on_tx(&mut self, node: NodeHandle, frame: &CanFrame) -> bool {
        let Some(f) = self.nodes.get_mut(node.index()) else {
            return false;
        };
        if f.filter.is_some_and(|flt| !flt.matches(frame)) {
            return false;
        }
        let hit = if f.tx_duplicate_next > 0 {
            f.tx_duplicate_next -= 1;
            true
        } else {
            f.tx_duplicate_probability > 0.0 && self.rng.chance(f.tx_duplicate_probability)
        };
        if hit {
            self.counts.tx_duplicated += 1;
        }
        hit
    }
}

/// Host stalls: at seeded virtual times the host process pauses for a seeded duration (it is
/// descheduled, swapped out, stopped): the simulation runs on, the host neither sends nor reads.
/// The host-side bus wrapper asks [`HostStalls::due`] at each call and then
/// [`crate::world::SimBusClient::stall`]s.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct HostStalls {
    plan: Vec<(Instant, Duration)>,
    next: usize,
}

impl HostStalls {
    /// `count` stalls at uniform times in [0, `horizon`), each uniform in [1 µs, `max`], drawn
    /// from `rng`, in time order.
    pub fn draw(rng: &mut SimRng, count: usize, horizon: Duration, max: Duration) -> Self {
        let us = |d: Duration| u64::try_from(d.as_micros()).unwrap_or(u64::MAX).max(1);
        let (h, m) = (us(horizon), us(max));
        let mut plan: Vec<(Instant, Duration)> = (0..count)
            .map(|_| {
                let at = Instant::from_micros(rng.below(h));
                (at, Duration::from_micros(1 + rng.below(m)))
            })
            .collect();
        plan.sort();
        HostStalls { plan, next: 0 }
    }

    /// The whole plan, time order.
    pub fn plan(&self) -> &[(Instant, Duration)] {
        &self.plan
    }

    /// The total length of the stalls due at or before `now` that were not taken yet (`None`
    /// if none); they are consumed.
    pub fn due(&mut self, now: Instant) -> Option<Duration> {
        let mut total = Duration::ZERO;
        let mut any = false;
        while let Some(&(t, d)) = self.plan.get(self.next) {
            if t > now {
                break;
            }
            self.next += 1;
            total += d;
            any = true;
        }
        any.then_some(total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_stalls_are_drawn_in_order_within_bounds_and_consumed_once() {
        let mut rng = SimRng::new(42);
        let mut s = HostStalls::draw(
            &mut rng,
            20,
            Duration::from_millis(100),
            Duration::from_millis(8),
        );
        assert_eq!(s.plan().len(), 20);
        assert!(s.plan().windows(2).all(|w| w[0].0 <= w[1].0));
        assert!(
            s.plan()
                .iter()
                .all(|(t, d)| t.as_micros() < 100_000 && (1..=8_000).contains(&d.as_micros()))
        );
        let again = HostStalls::draw(
            &mut SimRng::new(42),
            20,
            Duration::from_millis(100),
            Duration::from_millis(8),
        );
        assert_eq!(again, s, "reproducible from the seed");
        let first = s.plan()[0];
        let t_mid = s.plan()[9].0;
        let expect: u128 = s.plan()[..10]
            .iter()
            .filter(|(t, _)| *t <= t_mid)
            .map(|(_, d)| d.as_micros())
            .sum();
        assert_eq!(s.due(Instant::ZERO).is_some(), first.0 == Instant::ZERO);
        let mut s2 = again.clone();
        assert_eq!(s2.due(t_mid).map(|d| d.as_micros()), Some(expect));
        assert_eq!(s2.due(t_mid), None, "consumed");
        assert_eq!(
            s2.due(Instant::from_millis(100)).map(|d| d.as_micros()),
            Some(s2.plan().iter().map(|(_, d)| d.as_micros()).sum::<u128>() - expect)
        );
    }
}
