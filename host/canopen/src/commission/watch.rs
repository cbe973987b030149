//! Supervision after commissioning — the paper's on-the-fly promise: notice a module added,
//! removed or swapped, stop the arm, and re-commission.
//!
//! Signals watched:
//! * heartbeats of every commissioned node (producer time set by commissioning): none within
//!   [`WatchOptions::heartbeat_timeout`] → [`Change::Lost`] (module removed or unpowered);
//! * boot-ups: of a commissioned node → [`Change::Reset`]; of any other node → [`Change::Unknown`];
//! * every [`WatchOptions::probe_period`], one LSS *identify non-configured remote slave*
//!   request (0x4C, the cheap CiA 305 probe): an answer means an unconfigured module is enabled
//!   on the chain → [`Change::NewModule`] (a module was plugged in or swapped; a fresh module has
//!   no node-ID and is otherwise silent).
//!
//! On a change the arm is stopped — NMT *stop* to all nodes (CiA 402 drives leave operational,
//! which the firmware treats as a fault: zero current, brake) — and [`commission`] runs again.
//! The new module list is compared with the old one ([`WatchEvent::diff`]). Re-commissioning
//! is the master's commissioning again (`protocol::master`): it needs no knowledge of the
//! assembly before ([`super::LssTiming::expected`] is passed on for reports only).
//!
//! A module *swapped* for another (same or other type) within the heartbeat timeout boots
//! without node-ID: the LSS probe sees it within one probe period → [`Change::NewModule`]; the
//! modules behind it keep their node-IDs but cannot be reached by LSS until it is addressed, so
//! re-commissioning runs the master's un-configure rounds (noted) and ends with the new serial
//! at that position and a model from the new record (`tests/tests/commission_watch.rs`).

use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::lss::{LssAddress, LssRequest, LssResponse};

use super::blocking::{BlockingBus, Unsolicited};
use super::{CommissionError, CommissionOptions, Commissioned, commission};
use crate::bus::{BusError, CanBus};

/// Options of [`watch`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WatchOptions {
    /// A commissioned node whose heartbeat is not seen for this long is lost.
    pub heartbeat_timeout: Duration,
    /// Period of the "new unconfigured module?" LSS probe.
    pub probe_period: Duration,
    /// Window of that probe.
    pub probe_window: Duration,
    /// Stop watching at this bus time (`None`: forever, or until `max_recommissions`).
    pub until: Option<Instant>,
    /// Stop after this many re-commissionings.
    pub max_recommissions: usize,
}

/// What changed on the bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Change {
    /// No heartbeat from this node within the timeout.
    Lost {
        /// Node.
        node: u8,
        /// Its serial.
        serial: u32,
    },
    /// A commissioned node booted again.
    Reset {
        /// Node.
        node: u8,
        /// Its serial (as commissioned).
        serial: u32,
    },
    /// A node that was not commissioned booted.
    Unknown {
        /// Node.
        node: u8,
    },
    /// An unconfigured module answered the LSS probe.
    NewModule,
}

impl std::fmt::Display for Change {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Change::Lost { node, serial } => {
                write!(f, "node {node} (serial {serial}): heartbeat lost")
            }
            Change::Reset { node, serial } => {
                write!(f, "node {node} (serial {serial}): booted again")
            }
            Change::Unknown { node } => write!(
                f,
                "node {node}: boot-up of a node that was not commissioned"
            ),
            Change::NewModule => write!(f, "an unconfigured module is enabled on the chain"),
        }
    }
}

/// One detected change and what re-commissioning gave.
#[derive(Debug)]
pub struct WatchEvent {
    /// Bus time of the detection.
    pub at: Instant,
    /// What was seen.
    pub change: Change,
    /// Serials before, base first.
    pub before: Vec<u32>,
    /// The re-commissioning.
    pub result: Result<Commissioned, CommissionError>,
}

impl WatchEvent {
    /// `(removed serials, added serials)` between before and after (empty after a failure).
    pub fn diff(&self) -> (Vec<u32>, Vec<u32>) {
        let after: Vec<u32> = match &self.result {
            Ok(c) => c.modules.iter().map(|m| m.serial).collect(),
            Err(_) => return (Vec::new(), Vec::new()),
        };
        let removed = self
            .before
            .iter()
            .filter(|s| !after.contains(s))
            .copied()
            .collect();
        let added = after
            .iter()
            .filter(|s| !self.before.contains(s))
            .copied()
            .collect();
        (removed, added)
    }
}

/// Why watching ended.
#[derive(Debug)]
pub struct WatchOutcome {
    /// Every change and its re-commissioning, in order.
    pub events: Vec<WatchEvent>,
    /// The bus failed (watching stopped).
    pub bus_error: Option<BusError>,
}

fn addresses(c: &Commissioned) -> Vec<LssAddress> {
    c.modules
        .iter()
        .map(|m| LssAddress::from_parts([m.vendor_id, m.product_code, m.revision, m.serial]))
        .collect()
}

fn serials(c: &Commissioned) -> Vec<(u8, u32)> {
    c.modules.iter().map(|m| (m.node_id, m.serial)).collect()
}

enum Seen {
    Change(Change),
    Quiet,
}

/// Longest a `--watch` probe may take, in probe windows (it waits one window, extended by at
/// most 16 frames that may have delayed it): past it, [`BusError::Bound`].
pub const PROBE_BOUND_WINDOWS: u32 = 20;

fn observe<B: CanBus + ?Sized>(
    bus: &mut B,
    nodes: &[(u8, u32)],
    w: &WatchOptions,
    stop_at: Option<Instant>,
    stop: Option<super::StopFlag>,
) -> Result<Option<(Instant, Change)>, BusError> {
    let mut link = BlockingBus::new(bus);
    link.set_stop(stop);
    let start = link.now();
    let mut last: Vec<Instant> = vec![start; nodes.len()];
    let mut next_probe = start + w.probe_period;
    loop {
        let hb_deadline = last.iter().map(|t| *t + w.heartbeat_timeout).min();
        let mut deadline = hb_deadline.map_or(next_probe, |d| d.min(next_probe));
        if let Some(u) = stop_at {
            if link.now() >= u {
                return Ok(None);
            }
            deadline = deadline.min(u);
        }
        let f = link.recv(deadline)?;
        for u in link.take_unsolicited() {
            let seen = match u {
                Unsolicited::Heartbeat(n, _, t) => {
                    if let Some(k) = nodes.iter().position(|(m, _)| *m == n.get()) {
                        last[k] = t;
                    }
                    Seen::Quiet
                }
                Unsolicited::BootUp(n, _) => match nodes.iter().find(|(m, _)| *m == n.get()) {
                    Some((node, serial)) => Seen::Change(Change::Reset {
                        node: *node,
                        serial: *serial,
                    }),
                    None => Seen::Change(Change::Unknown { node: n.get() }),
                },
            };
            if let Seen::Change(c) = seen {
                return Ok(Some((link.now(), c)));
            }
        }
        if f.is_some() {
            continue;
        }
        let now = link.now();
        if let Some(k) = last.iter().position(|t| *t + w.heartbeat_timeout <= now) {
            let (node, serial) = nodes[k];
            return Ok(Some((now, Change::Lost { node, serial })));
        }
        if now >= next_probe {
            link.bound(
                "watch: the LSS probe for a new module".into(),
                w.probe_window * PROBE_BOUND_WINDOWS,
            );
            let answered = any_unconfigured(&mut link, w.probe_window)?;
            link.clear_bound();
            if answered {
                return Ok(Some((link.now(), Change::NewModule)));
            }
            next_probe = link.now() + w.probe_period;
        }
    }
}

/// "Is an unconfigured module enabled?": the CiA 305 *identify non-configured remote slave*
/// request (0x4C), true at the first answer (0x50) within `window` after the request is on the
/// bus. Only an unconfigured module whose chain input is asserted answers — one plugged in
/// after the last commissioned module, or swapped in (its input is driven by its configured
/// neighbour). The window is extended (at most 16 times) by frames that may have delayed the
/// request or the answer.
fn any_unconfigured<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    window: Duration,
) -> Result<bool, BusError> {
    let mut b = [0u8; 8];
    LssRequest::IdentifyNonConfigured.emit(&mut b);
    if let Some(f) = CanFrame::new_standard(protocol::cob::LSS_MASTER_TO_SLAVE, &b) {
        link.send(&f)?;
    }
    let mut deadline = link.tx_done() + window;
    let mut extensions = 0;
    while let Some(f) = link.recv(deadline)? {
        if f.cob_id() == Some(protocol::cob::LSS_SLAVE_TO_MASTER)
            && LssResponse::parse(f.payload()) == LssResponse::IdentifyNonConfigured
        {
            return Ok(true);
        }
        if extensions < 16 {
            extensions += 1;
            deadline = deadline
                .max(link.now() + window)
                .max(link.tx_done() + window);
        }
    }
    Ok(false)
}

/// Stops every node: NMT stop (0x02) to all.
pub fn stop_all<B: CanBus + ?Sized>(bus: &mut B) -> Result<(), BusError> {
    BlockingBus::new(bus).nmt(0x02, None)
}

/// Watches `bus` after `current` was commissioned (see the module docs), re-commissioning with
/// `opts` after each change; `on_event` sees every event as it happens. The re-commissionings
/// keep `opts` except `expected_modules` (the assembly is allowed to change).
pub fn watch<B: CanBus + ?Sized>(
    bus: &mut B,
    opts: &CommissionOptions,
    w: &WatchOptions,
    current: &Commissioned,
    on_event: &mut dyn FnMut(&WatchEvent),
) -> WatchOutcome {
    let mut nodes = serials(current);
    let mut events = Vec::new();
    // The assembly as it was is the best guess of the one to come (a module that was swapped
    // costs a wrong guess at its position).
    let mut reopts = CommissionOptions {
        expected_modules: None,
        ..opts.clone()
    };
    reopts.lss.expected = addresses(current);
    loop {
        if events.len() >= w.max_recommissions {
            return WatchOutcome {
                events,
                bus_error: None,
            };
        }
        let seen = match observe(bus, &nodes, w, w.until, opts.stop) {
            Ok(s) => s,
            Err(e) => {
                return WatchOutcome {
                    events,
                    bus_error: Some(e),
                };
            }
        };
        let Some((at, change)) = seen else {
            return WatchOutcome {
                events,
                bus_error: None,
            };
        };
        log::warn!("watch: {change}; stopping the arm and re-commissioning");
        if let Err(e) = stop_all(bus) {
            return WatchOutcome {
                events,
                bus_error: Some(e),
            };
        }
        let result = commission(bus, &reopts);
        if let Ok(c) = &result {
            nodes = serials(c);
            reopts.lss.expected = addresses(c);
        } else {
            nodes.clear();
        }
        let ev = WatchEvent {
            at,
            change,
            before: events
                .last()
                .and_then(|e: &WatchEvent| e.result.as_ref().ok())
                .map_or_else(
                    || current.modules.iter().map(|m| m.serial).collect(),
                    |c| c.modules.iter().map(|m| m.serial).collect(),
                ),
            result,
        };
        on_event(&ev);
        events.push(ev);
    }
}
