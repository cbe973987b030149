//! Unit tests of the cyclic machine against scripted slaves: every expected frame and value is
//! written out by hand from CiA 301/402 and the module docs, not computed by the machine.

use super::*;
use crate::wire::CanFrame;

const SERIALS: [u32; 5] = [1001, 1002, 1003, 1004, 1005];

fn n(k: u8) -> NodeId {
    NodeId::new(k).unwrap()
}

/// Five joints on nodes 1, 2, 4, 5, 7 (links at 3 and 6): two torque groups, 0x201 (joints
/// 0..=3) and 0x207 (joint 4). Rated torque 100 N·m, limit 50 N·m (500 ‰).
fn joints() -> [JointSpec; 5] {
    let nodes = [1, 2, 4, 5, 7];
    core::array::from_fn(|j| JointSpec {
        node: n(nodes[j]),
        serial: SERIALS[j],
        joint_type: JointType::Revolute,
        rated_torque: 100.0,
        torque_limit: 50.0,
    })
}

fn cfg() -> Config {
    Config {
        period: Duration::from_millis(2),
        bitrate: 1_000_000,
        layout: TpdoLayout::PositionVelocity,
        host: n(0x7F),
        host_heartbeat: Duration::from_millis(10),
        consumer_ms: 50,
        max_consecutive_misses: 3,
        sdo: ClientConfig {
            timeout: Duration::from_millis(5),
            retries: 1,
            blksize: 127,
            crc: true,
        },
        configure_bound: Duration::from_millis(500),
        enable_bound: Duration::from_millis(500),
        stop_bound: Duration::from_millis(600),
    }
}

/// Scripted SDO servers: answer every expedited request at once. Uploads: 0x2004 → 0 (record
/// valid), 0x1018:4 → the serial, 0x2006 → 4096, 0x6041 → `statusword(node)`.
struct Slaves {
    statusword: fn(u8) -> u16,
    /// Answer at all.
    alive: bool,
    /// Every frame the machine sent, with the time.
    sent: heapless::Vec<(Instant, CanFrame), 1024>,
}

impl Slaves {
    fn new() -> Self {
        Slaves {
            statusword: |_| 0x0027,
            alive: true,
            sent: heapless::Vec::new(),
        }
    }

    fn answer(&self, f: &CanFrame) -> Option<CanFrame> {
        let id = f.cob_id()?;
        if !self.alive || !(0x601..=0x67F).contains(&id) {
            return None;
        }
        let node = (id - 0x600) as u8;
        let p = f.payload();
        let (index, sub) = (u16::from_le_bytes([p[1], p[2]]), p[3]);
        let mut b = [0u8; 8];
        b[1..4].copy_from_slice(&p[1..4]);
        match p[0] {
            0x40 => {
                let (len, v): (u8, u32) = match (index, sub) {
                    (0x2004, 0) => (4, 0),
                    (0x1018, 4) => (
                        4,
                        SERIALS[[1u8, 2, 4, 5, 7].iter().position(|&k| k == node)?],
                    ),
                    (0x2006, 0) => (4, 4096),
                    (0x6041, 0) => (2, u32::from((self.statusword)(node))),
                    _ => return None,
                };
                // Expedited, size indicated: 0x43 | (4 − len) << 2.
                b[0] = 0x43 | ((4 - len) << 2);
                b[4..8].copy_from_slice(&v.to_le_bytes());
            }
            0x2F | 0x2B | 0x23 => b[0] = 0x60,
            _ => return None,
        }
        CanFrame::new_standard(0x580 + u16::from(node), &b)
    }
}

/// Drains the machine's frames (answering SDO requests at once) and events until `stop`
/// returns true for an event or `until` passes; returns the time it ended.
fn run(
    m: &mut Cyclic<8>,
    s: &mut Slaves,
    mut now: Instant,
    until: Instant,
    mut stop: impl FnMut(&Event) -> bool,
) -> Instant {
    loop {
        while let Some(f) = m.poll_transmit() {
            let _ = s.sent.push((now, f));
            if let Some(r) = s.answer(&f) {
                m.handle_frame(now, &r);
            }
        }
        while let Some(e) = m.poll_event() {
            if stop(&e) {
                return now;
            }
        }
        let Some(t) = m.poll_timeout() else {
            return now;
        };
        if t > until {
            return now;
        }
        now = now.max(t);
        m.handle_timeout(now);
    }
}

fn configured() -> (Cyclic<8>, Slaves, Instant) {
    configured_with(cfg())
}

fn configured_with(cfg: Config) -> (Cyclic<8>, Slaves, Instant) {
    let mut m = Cyclic::<8>::new(&joints(), cfg).unwrap();
    let mut s = Slaves::new();
    let t0 = Instant::from_millis(1);
    m.configure(t0);
    let mut done = None;
    let now = run(&mut m, &mut s, t0, Instant::from_secs_f(1.0), |e| {
        if let Event::Done { action, error } = e {
            done = Some((*action, *error));
            return true;
        }
        false
    });
    assert_eq!(done, Some((Action::Configure, None)));
    assert!(m.is_ready());
    (m, s, now)
}

trait FromSecs {
    fn from_secs_f(s: f64) -> Instant;
}
impl FromSecs for Instant {
    fn from_secs_f(s: f64) -> Instant {
        Instant::from_micros((s * 1e6) as u64)
    }
}

fn ids(frames: &[(Instant, CanFrame)]) -> heapless::Vec<u16, 1024> {
    frames.iter().filter_map(|(_, f)| f.cob_id()).collect()
}

fn tpdo(node: u8, counts: i32, velocity: i32) -> CanFrame {
    let mut b = [0u8; 8];
    b[..4].copy_from_slice(&counts.to_le_bytes());
    b[4..].copy_from_slice(&velocity.to_le_bytes());
    CanFrame::new_standard(0x180 + u16::from(node), &b).unwrap()
}

#[test]
fn configuration_checks_first_then_writes_the_pdos_and_enables() {
    let (_m, s, _) = configured();
    let ids = ids(&s.sent);
    // NMT pre-operational to each joint comes after all ten refusal-check reads and before the
    // first write; NMT start after the last 0x1016 write.
    let first_nmt = ids.iter().position(|&i| i == 0).unwrap();
    let reads_before: usize = s.sent[..first_nmt]
        .iter()
        .filter(|(_, f)| f.payload()[0] == 0x40)
        .count();
    assert_eq!(reads_before, 10);
    assert!(
        s.sent[..first_nmt]
            .iter()
            .all(|(_, f)| f.payload()[0] == 0x40)
    );
    let nmt: heapless::Vec<[u8; 2], 16> = s
        .sent
        .iter()
        .filter(|(_, f)| f.cob_id() == Some(0))
        .map(|(_, f)| [f.payload()[0], f.payload()[1]])
        .collect();
    assert_eq!(
        &nmt[..],
        &[
            [0x80, 1],
            [0x80, 2],
            [0x80, 4],
            [0x80, 5],
            [0x80, 7],
            [0x01, 1],
            [0x01, 2],
            [0x01, 4],
            [0x01, 5],
            [0x01, 7]
        ]
    );
    // Joint 4 (node 7, slot 0 of group 0x207) and joint 2 (node 4, slot 2 of 0x201).
    let writes = |node: u16| -> heapless::Vec<[u8; 8], 32> {
        s.sent
            .iter()
            .filter(|(_, f)| f.cob_id() == Some(0x600 + node) && f.payload()[0] != 0x40)
            .map(|(_, f)| f.payload().try_into().unwrap())
            .collect()
    };
    let w7 = writes(7);
    assert_eq!(w7[0], [0x23, 0x00, 0x14, 0x01, 0x07, 0x02, 0, 0]);
    let w4 = writes(4);
    assert_eq!(w4[0], [0x23, 0x00, 0x14, 0x01, 0x01, 0x02, 0, 0]);
    // 0x1600: 0 entries, 2 dummies (0x0003_0010), 0x6071:00/16, 3 entries.
    assert_eq!(w4[2], [0x2F, 0x00, 0x16, 0x00, 0, 0, 0, 0]);
    assert_eq!(w4[3], [0x23, 0x00, 0x16, 0x01, 0x10, 0x00, 0x03, 0x00]);
    assert_eq!(w4[5], [0x23, 0x00, 0x16, 0x03, 0x10, 0x00, 0x71, 0x60]);
    assert_eq!(w4[6], [0x2F, 0x00, 0x16, 0x00, 3, 0, 0, 0]);
    // 0x1016:1 = 0x7F << 16 | 50 ms; then controlword 6, 7, 0x0F.
    let tail = &w4[w4.len() - 4..];
    assert_eq!(tail[0], [0x23, 0x16, 0x10, 0x01, 50, 0, 0x7F, 0]);
    assert_eq!(tail[1], [0x2B, 0x40, 0x60, 0x00, 0x06, 0, 0, 0]);
    assert_eq!(tail[2], [0x2B, 0x40, 0x60, 0x00, 0x07, 0, 0, 0]);
    assert_eq!(tail[3], [0x2B, 0x40, 0x60, 0x00, 0x0F, 0, 0, 0]);
}

#[test]
fn one_cycle_sends_torques_then_heartbeat_and_sync_and_collects_every_joint() {
    let (mut m, mut s, now) = configured();
    s.sent.clear();
    // 12.34 N·m of 100 N·m rated → 123 ‰; 80 N·m clamps at the 50 N·m limit = 500 ‰;
    // −0.05 N·m → −0.5 ‰ rounds away from zero → −1 ‰.
    let tau = [12.34, 80.0, -0.05, 0.0, -80.0];
    // Called 12 ms after configuration: the host heartbeat (10 ms) is due, and the grid point
    // has passed — an overrun: SYNC follows the torque frames' bus time (135 + 75 bits =
    // 210 µs at 1 Mbit/s).
    let call = now + Duration::from_millis(12);
    m.cycle(call, &tau, Pace::Grid).unwrap();
    assert_eq!(m.counters().overruns, 1);
    let first: heapless::Vec<CanFrame, 8> = core::iter::from_fn(|| m.poll_transmit()).collect();
    assert_eq!(first.len(), 2, "{first:?}");
    assert_eq!(first[0].cob_id(), Some(0x201));
    assert_eq!(
        first[0].payload(),
        &[123, 0, 0xF4, 0x01, 0xFF, 0xFF, 0, 0][..]
    );
    assert_eq!(first[1].cob_id(), Some(0x207));
    assert_eq!(first[1].payload(), &[0x0C, 0xFE][..]);
    let at = m.poll_timeout().unwrap();
    assert_eq!(at, call + Duration::from_micros(210));
    m.handle_timeout(at);
    let next: heapless::Vec<CanFrame, 8> = core::iter::from_fn(|| m.poll_transmit()).collect();
    // The host heartbeat (due): right before SYNC.
    assert_eq!(
        next.iter()
            .map(|f| f.cob_id().unwrap())
            .collect::<heapless::Vec<u16, 8>>()[..],
        [0x77F, 0x080]
    );
    assert_eq!(next[0].payload(), &[0x05]);
    assert_eq!(next[1].payload(), &[] as &[u8]);
    // TPDOs in any order; the last one completes the cycle at once.
    for (k, node) in [7u8, 1, 5, 2, 4].into_iter().enumerate() {
        assert_eq!(m.poll_event(), None, "not complete after {k} TPDOs");
        m.handle_frame(
            at + Duration::from_micros(100),
            &tpdo(node, 1000 * i32::from(node), -i32::from(node)),
        );
    }
    assert_eq!(m.poll_event(), Some(Event::Sampled { sync: at }));
    for (j, node) in [1, 2, 4, 5, 7].into_iter().enumerate() {
        let r = m.reading(j);
        assert_eq!((r.counts, r.velocity, r.fresh), (1000 * node, -node, true));
    }
    // A TPDO after the window is late, not taken.
    m.handle_frame(at + Duration::from_micros(900), &tpdo(2, 5, 5));
    assert_eq!(m.counters().late_tpdos, 1);
    assert_eq!(m.reading(1).counts, 2000);
    // Next grid point: one period later; a cycle commanded in time meets it exactly.
    assert_eq!(m.next_sync(), at + Duration::from_millis(2));
    let t = at + Duration::from_micros(1000);
    m.cycle(t, &[0.0; 5], Pace::Grid).unwrap();
    while m.poll_transmit().is_some() {}
    assert_eq!(m.poll_timeout(), Some(at + Duration::from_millis(2)));
    m.handle_timeout(at + Duration::from_millis(2));
    assert_eq!(
        m.poll_transmit().and_then(|f| f.cob_id()),
        Some(0x080),
        "no heartbeat due"
    );
    assert_eq!(m.counters().overruns, 1);
    m.handle_timeout(at + Duration::from_millis(4));
    assert_eq!(
        m.poll_event(),
        Some(Event::Sampled {
            sync: at + Duration::from_millis(2)
        })
    );
    assert_eq!(m.counters().missed_tpdos, 5);
    let at = at + Duration::from_millis(4);
    // Bad torque: refused, nothing queued.
    let e = m.cycle(at, &[0.0, 0.0, f64::NAN, 0.0, 0.0], Pace::Grid);
    assert!(
        matches!(e, Err(CommandError::NonFinite { joint: 2, node, .. }) if node == n(4)),
        "{e:?}"
    );
    assert_eq!(
        m.cycle(at, &[0.0; 4], Pace::Grid),
        Err(CommandError::TorqueLength {
            expected: 5,
            got: 4
        })
    );
    assert_eq!(m.poll_transmit(), None);
}

#[test]
fn missing_tpdos_are_stale_then_lost_naming_the_joint() {
    let (mut m, _s, mut now) = configured();
    let tau = [0.0; 5];
    for k in 1..=4u32 {
        m.cycle(now, &tau, Pace::Grid).unwrap();
        while m.poll_transmit().is_some() {}
        let at = m.poll_timeout().unwrap();
        m.handle_timeout(at);
        while m.poll_transmit().is_some() {}
        // Every joint but node 5 (joint 3) answers.
        for node in [1u8, 2, 4, 7] {
            m.handle_frame(
                at + Duration::from_micros(200),
                &tpdo(node, i32::from(node), 0),
            );
        }
        assert_eq!(
            m.poll_event(),
            None,
            "cycle {k}: open until the window ends"
        );
        let end = m.poll_timeout().unwrap();
        assert_eq!(end, at + Duration::from_millis(2), "window = one period");
        m.handle_timeout(end);
        assert_eq!(m.poll_event(), Some(Event::Sampled { sync: at }));
        assert!(!m.reading(3).fresh, "cycle {k}");
        assert!((0..5).filter(|&j| j != 3).all(|j| m.reading(j).fresh));
        let lost = m.poll_event();
        if k <= 3 {
            assert_eq!(lost, None, "cycle {k}");
        } else {
            assert_eq!(
                lost,
                Some(Event::TpdoLost {
                    joint: 3,
                    node: n(5),
                    serial: 1004,
                    misses: 4
                })
            );
        }
        assert_eq!(m.counters().missed_tpdos, u64::from(k));
        now = end;
    }
}

#[test]
fn heartbeat_loss_and_emcy_are_typed_events_naming_the_module() {
    let (mut m, _s, now) = configured();
    let watched = [(n(1), 1001), (n(3), 3003), (n(7), 1005)];
    m.watch(&watched, Duration::from_millis(300), now);
    let hb = |k: u16, st: u8| CanFrame::new_standard(0x700 + k, &[st]).unwrap();
    // Nodes 1 and 7 keep beating; link node 3 is silent.
    let mut t = now;
    let mut events: heapless::Vec<Event, 16> = heapless::Vec::new();
    while t < now + Duration::from_millis(400) {
        t += Duration::from_millis(100);
        m.handle_frame(t, &hb(1, 0x05));
        m.handle_frame(t, &hb(7, 0x05));
        m.handle_timeout(t);
        while let Some(e) = m.poll_event() {
            let _ = events.push(e);
        }
    }
    assert_eq!(
        &events[..],
        &[Event::HeartbeatLost {
            node: n(3),
            serial: 3003,
            timeout: Duration::from_millis(300)
        }]
    );
    // A joint in pre-operational, a boot-up.
    m.handle_frame(t, &hb(7, 0x7F));
    assert_eq!(
        m.poll_event(),
        Some(Event::NodeState {
            node: n(7),
            serial: 1005,
            state: NmtState::PreOperational
        })
    );
    m.handle_frame(t, &hb(1, 0x00));
    assert_eq!(
        m.poll_event(),
        Some(Event::NodeReset {
            node: n(1),
            serial: 1001
        })
    );
    // EMCY 0x8250 (RPDO timeout) from node 4 = joint 2.
    let e = CanFrame::new_standard(0x084, &[0x50, 0x82, 0x11, 1, 2, 3, 4, 5]).unwrap();
    m.handle_frame(t, &e);
    assert_eq!(
        m.poll_event(),
        Some(Event::Emcy {
            node: n(4),
            joint: Some(2),
            emcy: Emcy {
                error_code: 0x8250,
                error_register: 0x11,
                vendor: [1, 2, 3, 4, 5]
            }
        })
    );
}

#[test]
fn a_drive_that_refuses_to_enable_fails_configuration_and_every_joint_is_disabled() {
    let mut m = Cyclic::<8>::new(&joints(), cfg()).unwrap();
    let mut s = Slaves::new();
    // Node 4 stays in "switch on disabled" (0x0040).
    s.statusword = |node| if node == 4 { 0x0040 } else { 0x0027 };
    let t0 = Instant::from_millis(1);
    m.configure(t0);
    let mut done = None;
    run(&mut m, &mut s, t0, Instant::from_secs_f(2.0), |e| {
        if let Event::Done { error, .. } = e {
            done = Some(*error);
            return true;
        }
        false
    });
    assert_eq!(
        done,
        Some(Some(Error::NotEnabled {
            node: n(4),
            serial: 1003,
            statusword: 0x0040
        }))
    );
    assert!(!m.is_ready());
    // After the refusing statusword: controlword 0 to every joint, then NMT pre-operational.
    let k = s
        .sent
        .iter()
        .position(|(_, f)| f.cob_id() == Some(0x604) && f.payload()[..3] == [0x40, 0x41, 0x60])
        .unwrap();
    let after = &s.sent[k + 1..];
    for node in [1u16, 2, 4, 5, 7] {
        assert!(
            after.iter().any(|(_, f)| f.cob_id() == Some(0x600 + node)
                && f.payload()[..5] == [0x2B, 0x40, 0x60, 0x00, 0x00]),
            "no disable for node {node}"
        );
    }
    let nmt: heapless::Vec<[u8; 2], 8> = after
        .iter()
        .filter(|(_, f)| f.cob_id() == Some(0))
        .map(|(_, f)| [f.payload()[0], f.payload()[1]])
        .collect();
    assert_eq!(
        &nmt[..],
        &[[0x80, 1], [0x80, 2], [0x80, 4], [0x80, 5], [0x80, 7]]
    );
    // Stopped for good: no deadline, nothing to send.
    assert_eq!(m.poll_timeout(), None);
    assert_eq!(m.poll_transmit(), None);
}

#[test]
fn stop_with_silent_modules_ends_within_its_bound_and_still_sends_pre_operational() {
    // Real-bus SDO timeouts: 3 attempts × 100 ms per write, 3 writes per joint — far beyond
    // the 600 ms bound without it.
    let mut c = cfg();
    c.sdo.timeout = Duration::from_millis(100);
    c.sdo.retries = 2;
    let (mut m, mut s, now) = configured_with(c);
    s.alive = false;
    s.sent.clear();
    m.stop(now);
    let mut done = None;
    let end = run(&mut m, &mut s, now, now + Duration::from_secs(5), |e| {
        if let Event::Done { action, error } = e {
            done = Some((*action, *error));
            return true;
        }
        false
    });
    assert!(end - now <= Duration::from_millis(600), "{:?}", end - now);
    assert!(
        end - now >= Duration::from_millis(300),
        "node 1's first write alone takes 300 ms"
    );
    let Some((Action::Stop, Some(Error::Sdo { node, .. }))) = done else {
        panic!("{done:?}");
    };
    assert_eq!(node, n(1));
    let nmt = s
        .sent
        .iter()
        .filter(|(_, f)| f.cob_id() == Some(0) && f.payload()[0] == 0x80)
        .count();
    assert_eq!(nmt, 5);
    assert_eq!(m.poll_timeout(), None, "stopped: heartbeat and SYNC end");
}

#[test]
fn while_sdo_transfers_wait_the_feed_and_heartbeat_keep_their_period() {
    let (mut m, mut s, now) = configured();
    s.alive = false;
    s.sent.clear();
    m.quick_stop(now);
    let end = run(&mut m, &mut s, now, now + Duration::from_secs(5), |e| {
        matches!(e, Event::Done { .. })
    });
    // Zero torques + SYNC every 2 ms, the heartbeat every 10 ms, for the whole bound.
    let syncs: heapless::Vec<Instant, 512> = s
        .sent
        .iter()
        .filter(|(_, f)| f.cob_id() == Some(0x080))
        .map(|(t, _)| *t)
        .collect();
    let span = (end - now).as_micros() as usize;
    assert!(
        syncs.len() >= span / 2000,
        "{} SYNCs in {span} µs",
        syncs.len()
    );
    assert!(
        syncs
            .windows(2)
            .all(|w| w[1] - w[0] == Duration::from_millis(2))
    );
    let hbs = s
        .sent
        .iter()
        .filter(|(_, f)| f.cob_id() == Some(0x77F))
        .count();
    assert!(hbs >= span / 10_000, "{hbs} heartbeats in {span} µs");
    // Every SYNC follows the zero torques of both groups.
    for (k, (_, f)) in s.sent.iter().enumerate() {
        if f.cob_id() == Some(0x080) {
            assert_eq!(s.sent[k - 2].1.cob_id(), Some(0x201));
            assert_eq!(s.sent[k - 2].1.payload(), &[0; 8]);
            assert_eq!(s.sent[k - 1].1.cob_id(), Some(0x207));
        }
    }
}
