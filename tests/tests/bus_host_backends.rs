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

/// modrob's own-frame echo over socketcand (`< ownframes >`): our client asks for it and gets
/// each of its frames back as an echo; a client that does not ask (python-can's protocol) sees
/// the frame once as `< frame … >` and nothing of its own; a server that refuses the command (a
/// real socketcand) leaves the connection without echoes.
#[test]
fn socketcand_own_frame_echo_is_opt_in() {
    use std::io::{Read, Write};
    let hub = SocketcandServer::spawn_hub("127.0.0.1:0", "can0").unwrap();
    let port = hub.local_addr().port();
    let mut a = SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
    assert!(a.echoes(), "the hub answers < ownframes >");
    let mut plain = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    plain
        .set_read_timeout(Some(std::time::Duration::from_millis(300)))
        .unwrap();
    let mut buf = [0u8; 256];
    let mut said = |s: &mut std::net::TcpStream, cmd: &str| {
        s.write_all(cmd.as_bytes()).unwrap();
        let n = s.read(&mut buf).unwrap();
        String::from_utf8_lossy(&buf[..n]).into_owned()
    };
    let _hi = said(&mut plain, "< open can0 >");
    let _ok = said(&mut plain, "< rawmode >");
    std::thread::sleep(std::time::Duration::from_millis(30));
    let f = CanFrame::new_standard(0x605, &[0x40, 0x18, 0x10, 0x01]).unwrap();
    a.send(&f).unwrap();
    let r = a
        .recv_timed(a.now() + Duration::from_secs(2))
        .unwrap()
        .expect("the echo");
    assert!(r.echo && r.frame == f, "{r:?}");
    // The plain client: the frame once, as a frame; it sends one too, and `a` gets it as a
    // frame (not an echo), while the plain client gets nothing back.
    let mut text = String::new();
    while !text.contains(" >") || text.trim_start_matches("< ok >").is_empty() {
        let n = plain.read(&mut buf).expect("the frame within 300 ms");
        text.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    // (the rawmode `< ok >` may come first)
    let text = text.trim_start_matches("< ok >");
    assert!(
        text.starts_with("< frame 605 ") && !text.contains("sent"),
        "{text}"
    );
    plain.write_all(b"< send 123 1 AB >").unwrap();
    let r = a
        .recv_timed(a.now() + Duration::from_secs(2))
        .unwrap()
        .expect("the plain client's frame");
    assert!(!r.echo && r.frame.cob_id() == Some(0x123), "{r:?}");
    assert!(
        plain.read(&mut buf).is_err(),
        "a client that did not ask gets none of its own frames"
    );
    // A server without the extension (socketcand's answer to an unknown command).
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let lport = l.local_addr().unwrap().port();
    let server = std::thread::spawn(move || {
        let (mut s, _) = l.accept().unwrap();
        let mut b = [0u8; 128];
        s.write_all(b"< hi >").unwrap();
        for reply in ["< ok >", "< ok >", "< error unknown command >"] {
            let _ = s.read(&mut b).unwrap();
            s.write_all(reply.as_bytes()).unwrap();
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    });
    let c = SocketcandBus::connect("127.0.0.1", lport, "can0").unwrap();
    assert!(!c.echoes(), "refused: no echoes");
    server.join().unwrap();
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
