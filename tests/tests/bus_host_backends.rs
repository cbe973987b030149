//! The host's `CanBus` trait over two backends with the same generic code: the in-process
//! simulated bus (virtual time, `sim::world::SimBusClient` through `modrob_lab::sim_bus`) and the
//! socketcand TCP client talking to `sim::socketcand` (real time).

#[path = "../../sim/tests/support/echo_node.rs"]
mod echo_node;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use modrob_canopen::bus::CanBus;
use modrob_canopen::bus::socketcand::SocketcandBus;
use modrob_lab::sim_bus::SimBus;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::bus::NodeConfig;
use sim::socketcand::{RealtimeOptions, SocketcandServer, serve_realtime};
use sim::world::SimBusClient;

fn node5_client(seed: u64) -> SimBus<SimBusClient> {
    SimBus(SimBusClient::attach(
        echo_node::world_with_node5(seed),
        NodeConfig::named("host"),
    ))
}

/// Generic master-side code: request, wait for the answer (skipping heartbeats), return the
/// bus-clock round trip; then check a quiet wait ends at its deadline.
fn request_response<B: CanBus>(bus: &mut B) -> Duration {
    let req = CanFrame::new_standard(0x605, &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0]).unwrap();
    let t0 = bus.now();
    bus.send(&req).unwrap();
    let deadline = t0 + Duration::from_millis(500);
    loop {
        let f = bus
            .recv(deadline)
            .unwrap()
            .expect("answer before the deadline");
        if f.cob_id() == Some(0x585) {
            assert_eq!(f.payload(), req.payload());
            return bus.now() - t0;
        }
        assert_eq!(
            f.cob_id(),
            Some(0x705),
            "only heartbeats besides the answer"
        );
    }
}

#[test]
fn simulated_backend_in_virtual_time() {
    let mut bus = node5_client(1); // `modrob_lab::sim_bus::SimBus` makes it a `CanBus`
    bus.advance_until(Instant::from_millis(10));
    let rt = request_response(&mut bus);
    // Two 8-byte frames at 1 Mbit/s: well under 300 µs of bus time.
    assert!(
        rt > Duration::from_micros(200) && rt < Duration::from_micros(300),
        "{rt:?}"
    );
    // A quiet wait in virtual time returns None exactly at the deadline (heartbeats aside).
    let d = bus.now() + Duration::from_micros(100);
    assert_eq!(bus.recv(d).unwrap(), None);
    assert_eq!(bus.now(), d);
}

#[test]
fn socketcand_backend_against_the_realtime_simulator() {
    let (tx, rx) = mpsc::channel();
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let sim = std::thread::spawn(move || {
        let server = SocketcandServer::bind("127.0.0.1:0", "can0").unwrap();
        tx.send(server.local_addr()).unwrap();
        let mut client = node5_client(2);
        serve_realtime(
            &mut client,
            &server,
            &RealtimeOptions {
                duration: Some(Duration::from_secs(20)),
                stop: Some(st),
            },
        )
    });
    let addr = rx.recv().unwrap();
    let mut bus = SocketcandBus::connect("127.0.0.1", addr.port(), "can0").unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let rt = request_response(&mut bus);
    assert!(rt < Duration::from_millis(100), "{rt:?}");
    stop.store(true, Ordering::Relaxed);
    let stats = sim.join().unwrap();
    assert_eq!(stats.frames_in, 1);
}

#[test]
fn socketcand_backend_through_a_hub_has_no_echo() {
    let hub = SocketcandServer::spawn_hub("127.0.0.1:0", "can0").unwrap();
    let port = hub.local_addr().port();
    let mut a = SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
    let mut b = SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let f = CanFrame::new_standard(0x000, &[0x81, 0x05]).unwrap();
    a.send(&f).unwrap();
    let d = b.now() + Duration::from_secs(2);
    assert_eq!(b.recv(d).unwrap(), Some(f));
    let t0 = a.now();
    assert_eq!(a.recv(t0 + Duration::from_millis(100)).unwrap(), None);
    assert!(a.now() - t0 >= Duration::from_millis(100));
    // Wrong channel: a clear protocol error naming the endpoint.
    let e = SocketcandBus::connect("127.0.0.1", port, "vcan9")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("/vcan9") && e.contains("reply to open"), "{e}");
}

mod socketcand_text {
    use super::*;
    use embedded_can::Frame;
    use proptest::prelude::*;

    fn frame() -> impl Strategy<Value = CanFrame> {
        (
            any::<bool>(),
            any::<u32>(),
            proptest::collection::vec(any::<u8>(), 0..=8),
        )
            .prop_map(|(ext, id, data)| {
                if ext {
                    let id = embedded_can::ExtendedId::new(id & 0x1FFF_FFFF).unwrap();
                    CanFrame::new(embedded_can::Id::Extended(id), &data).unwrap()
                } else {
                    CanFrame::new_standard((id & 0x7FF) as u16, &data).unwrap()
                }
            })
    }

    proptest! {
        /// What the server (`sim::socketcand`) writes, the client (`modrob_canopen::bus::socketcand`)
        /// reads back to the same frame: id width, id, length and bytes.
        #[test]
        fn server_lines_parse_back_to_the_frame(f in frame(), us in any::<u32>()) {
            let line = sim::socketcand::format_frame(&f, std::time::Duration::from_micros(u64::from(us)));
            let back = modrob_canopen::bus::socketcand::parse_frame_msg(line.trim()).unwrap();
            prop_assert_eq!(back, f);
        }

        /// Arbitrary text never panics the parser (it returns a frame or nothing).
        #[test]
        fn arbitrary_text_never_panics(s in "\\PC{0,64}") {
            let _ = modrob_canopen::bus::socketcand::parse_frame_msg(&s);
            let _ = modrob_canopen::bus::socketcand::parse_frame_msg(&format!("< frame {s} >"));
        }
    }
}
