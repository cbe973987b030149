//! The discrete-event world: devices, wake-ups, the host endpoint, determinism from one seed.

use embedded_can::nb::Can;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::bus::{BusConfig, NodeConfig, NodeHandle, frame_bits};
use sim::port::SimCanPort;
use sim::trace::CandumpWriter;
use sim::world::{Device, DeviceCtx, SimBusClient, World};

fn f(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new_standard(id, data).unwrap()
}

/// Answers `0x600 + id` with `0x580 + id` (same data), sends a heartbeat `0x700 + id` every
/// 100 ms, and at random times (from its own stream) a `0x180 + id` frame.
struct Responder {
    id: u16,
    port: SimCanPort,
    next_hb: Instant,
    next_rand: Instant,
}

impl Device for Responder {
    fn poll(&mut self, now: Instant, ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        while let Ok(rx) = self.port.receive() {
            if rx.cob_id() == Some(0x600 + self.id) {
                let _ = self.port.transmit(&f(0x580 + self.id, rx.payload()));
            }
        }
        if now >= self.next_hb {
            let _ = self.port.transmit(&f(0x700 + self.id, &[0x05]));
            self.next_hb = now + Duration::from_millis(100);
        }
        if now >= self.next_rand {
            let _ = self
                .port
                .transmit(&f(0x180 + self.id, &[ctx.rng.below(256) as u8]));
            self.next_rand = now + Duration::from_micros(200 + ctx.rng.below(5000));
        }
        Some(self.next_hb.min(self.next_rand))
    }
}

fn world(seed: u64, n: u16) -> (World, Vec<NodeHandle>) {
    let mut w = World::new(seed, BusConfig::default());
    let mut nodes = Vec::new();
    for id in 1..=n {
        let port = w.attach_port(NodeConfig::named(format!("m{id}")));
        let node = port.node();
        nodes.push(node);
        w.add_device(
            Box::new(Responder {
                id,
                port,
                next_hb: Instant::ZERO,
                next_rand: Instant::from_micros(u64::from(id) * 10),
            }),
            Some(node),
        );
    }
    (w, nodes)
}

fn trace_of(seed: u64, corrupt_p: f64) -> String {
    let (mut w, nodes) = world(seed, 4);
    w.bus().borrow_mut().enable_trace();
    w.bus()
        .borrow_mut()
        .faults_mut()
        .node(nodes[0])
        .tx_corrupt_probability = corrupt_p;
    w.run_until(Instant::from_millis(300));
    let mut out = CandumpWriter::new(Vec::new(), "can0");
    for t in w.bus().borrow_mut().take_trace() {
        out.write(t.time, &t.frame).unwrap();
    }
    String::from_utf8(out.into_inner()).unwrap()
}

#[test]
fn same_seed_same_trace_different_seed_different_trace() {
    let a = trace_of(42, 0.05);
    let b = trace_of(42, 0.05);
    let c = trace_of(43, 0.05);
    assert!(a.lines().count() > 100, "{} frames", a.lines().count());
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn heartbeats_arrive_on_schedule() {
    let (mut w, _) = world(1, 1);
    let mut host = SimBusClient::attach(w, NodeConfig::named("host"));
    let mut hb = Vec::new();
    while let Some((t, fr)) = host.recv_timed(Instant::from_millis(350)).unwrap() {
        if fr.cob_id() == Some(0x701) {
            hb.push(t.as_micros());
        }
    }
    assert_eq!(host.now(), Instant::from_millis(350));
    // Queued at 0, 100, 200, 300 ms; each delivered one frame time (plus any random frame
    // ahead of it) later — always within 200 µs.
    assert_eq!(hb.len(), 4, "{hb:?}");
    for (k, t) in hb.iter().enumerate() {
        let due = k as u64 * 100_000;
        assert!(*t > due && *t < due + 200, "heartbeat {k} at {t} µs");
    }
    w = host.into_world();
    assert!(w.polls() > 0);
}

/// A device that only answers requests (no timers): exact round-trip times.
struct Echo {
    port: SimCanPort,
}

impl Device for Echo {
    fn poll(&mut self, _now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        while let Ok(rx) = self.port.receive() {
            if rx.cob_id() == Some(0x605) {
                let _ = self.port.transmit(&f(0x585, rx.payload()));
            }
        }
        None
    }
}

#[test]
fn host_request_response_takes_exactly_two_frame_times() {
    let mut w = World::new(3, BusConfig::default());
    let port = w.attach_port(NodeConfig::default());
    let node = port.node();
    w.add_device(Box::new(Echo { port }), Some(node));
    let mut host = SimBusClient::attach(w, NodeConfig::named("host"));
    host.advance_until(Instant::from_millis(1));
    let req = f(0x605, &[0x40, 0x00, 0x20, 0x00, 0, 0, 0, 0]);
    host.send(&req).unwrap();
    let got = host.recv_timed(Instant::from_millis(2)).unwrap();
    let resp = f(0x585, req.payload());
    let rt = u64::from(frame_bits(&req).total + frame_bits(&resp).total);
    assert_eq!(got, Some((Instant::from_micros(1000 + rt), resp)));
    // Nothing else comes: recv times out exactly at the deadline.
    assert_eq!(host.recv(Instant::from_millis(5)).unwrap(), None);
    assert_eq!(host.now(), Instant::from_millis(5));
    // Idle detection: after a request the bus goes quiet right after the response.
    host.send(&req).unwrap();
    let t = host.run_until_idle_or(Instant::from_millis(10));
    assert_eq!(t, Instant::from_micros(5000 + rt));
    assert_eq!(host.try_recv().unwrap(), Some(resp));
}

#[test]
fn host_send_queue_feeds_mailboxes_as_they_free() {
    let mut w = World::new(3, BusConfig::default());
    let port = w.attach_port(NodeConfig::default());
    let node = port.node();
    w.add_device(Box::new(Echo { port }), Some(node));
    let mut host = SimBusClient::attach(w, NodeConfig::named("host"));
    for i in 0..10u8 {
        host.send(&f(0x605, &[i])).unwrap();
    }
    let mut got = Vec::new();
    while let Some(fr) = host.recv(Instant::from_millis(10)).unwrap() {
        got.push(fr.payload()[0]);
    }
    assert_eq!(got, (0..10).collect::<Vec<u8>>(), "all answered, in order");
}

#[test]
fn a_device_waking_itself_in_the_past_cannot_stall_time() {
    struct Spin(u64);
    impl Device for Spin {
        fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
            self.0 += 1;
            Some(now)
        }
    }
    let mut w = World::new(0, BusConfig::default());
    w.add_device(Box::new(Spin(0)), None);
    w.run_until(Instant::from_micros(100));
    assert_eq!(w.now(), Instant::from_micros(100));
    assert_eq!(w.polls(), 101, "polled at 0, 1, …, 100 µs");
}
