//! socketcand server: handshake, relay without echo, and the real-time bridge onto a simulated bus,
//! exercised with a raw TCP client speaking the protocol as python-can does.

#[path = "support/echo_node.rs"]
mod echo_node;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration as StdDuration;

use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::bus::NodeConfig;
use sim::socketcand::{
    RealtimeOptions, SocketcandServer, format_frame, parse_send, serve_realtime,
};
use sim::world::SimBusClient;

/// A raw protocol client, reading one `< … >` message at a time.
struct Raw {
    s: TcpStream,
    buf: Vec<u8>,
}

impl Raw {
    fn connect(addr: SocketAddr, channel: &str) -> Raw {
        let s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(StdDuration::from_secs(5))).unwrap();
        let mut r = Raw { s, buf: Vec::new() };
        assert_eq!(r.msg(), "< hi >");
        r.cmd(&format!("< open {channel} >"));
        assert_eq!(r.msg(), "< ok >");
        r.cmd("< rawmode >");
        assert_eq!(r.msg(), "< ok >");
        // Frames are pushed only after the 10 ms handshake grace.
        std::thread::sleep(StdDuration::from_millis(30));
        r
    }

    fn cmd(&mut self, c: &str) {
        self.s.write_all(c.as_bytes()).unwrap();
    }

    fn msg(&mut self) -> String {
        loop {
            if let Some(end) = self.buf.iter().position(|&c| c == b'>') {
                let m = String::from_utf8(self.buf.drain(..=end).collect()).unwrap();
                return m.trim_start().to_string();
            }
            let mut chunk = [0u8; 256];
            let n = self.s.read(&mut chunk).expect("message within 5 s");
            assert!(n > 0, "server closed");
            self.buf.extend_from_slice(&chunk[..n]);
        }
    }

    fn nothing_within(&mut self, ms: u64) -> bool {
        self.s
            .set_read_timeout(Some(StdDuration::from_millis(ms)))
            .unwrap();
        let mut chunk = [0u8; 256];
        let r = self.s.read(&mut chunk);
        self.s
            .set_read_timeout(Some(StdDuration::from_secs(5)))
            .unwrap();
        match r {
            Ok(n) => {
                self.buf.extend_from_slice(&chunk[..n]);
                false
            }
            Err(_) => true,
        }
    }
}

#[test]
fn frame_text_is_contiguous_hex() {
    let f = CanFrame::new_standard(0x585, &[0x43, 0, 0x10, 0, 0x92, 1, 2, 0]).unwrap();
    assert_eq!(
        format_frame(&f, StdDuration::new(1_797_122_422, 190_356_000)),
        "< frame 585 1797122422.190356 4300100092010200 >"
    );
    let e = CanFrame::new_standard(0x080, &[]).unwrap();
    assert_eq!(
        format_frame(&e, StdDuration::ZERO),
        "< frame 080 0.000000  >"
    );
}

#[test]
fn send_parsing_accepts_unpadded_bytes_and_rejects_nonsense() {
    let f = parse_send(&["605", "8", "40", "0", "10", "0", "0", "0", "0", "0"]).unwrap();
    assert_eq!(
        f,
        CanFrame::new_standard(0x605, &[0x40, 0, 0x10, 0, 0, 0, 0, 0]).unwrap()
    );
    assert!(parse_send(&["1ABCDEF0", "0"]).unwrap().raw_id() == 0x1ABC_DEF0);
    assert_eq!(
        parse_send(&["605", "2", "1"]).unwrap_err(),
        "DLC 2 but 1 data bytes"
    );
    assert!(parse_send(&["805", "0"]).unwrap_err().contains("> 7FF"));
    assert!(parse_send(&["605", "9"]).unwrap_err().contains("DLC"));
    assert!(
        parse_send(&["605", "1", "1G"])
            .unwrap_err()
            .contains("byte 0")
    );
}

#[test]
fn hub_relays_to_the_others_without_echo_and_answers_commands() {
    let hub = SocketcandServer::spawn_hub("127.0.0.1:0", "can0").unwrap();
    let mut a = Raw::connect(hub.local_addr(), "can0");
    let mut b = Raw::connect(hub.local_addr(), "can0");
    let mut c = Raw::connect(hub.local_addr(), "can0");
    a.cmd("< send 605 8 40 0 10 0 0 0 0 0 >");
    for r in [&mut b, &mut c] {
        let m = r.msg();
        assert!(m.starts_with("< frame 605 "), "{m}");
        assert!(m.ends_with(" 4000100000000000 >"), "{m}");
    }
    assert!(a.nothing_within(100), "no echo to the sender");
    b.cmd("< send 1ABCDEF0 1 ff >");
    assert!(a.msg().ends_with(" FF >"));
    a.cmd("< echo >");
    assert_eq!(a.msg(), "< echo >");
    a.cmd("< bogus >");
    assert_eq!(a.msg(), "< error unknown command >");
    // Wrong bus name is refused.
    let mut d = Raw {
        s: TcpStream::connect(hub.local_addr()).unwrap(),
        buf: Vec::new(),
    };
    assert_eq!(d.msg(), "< hi >");
    d.cmd("< open vcan7 >");
    assert_eq!(d.msg(), "< error could not open bus >");
}

/// A world with the scripted node 5 (`support/echo_node.rs`) and a host endpoint for the server.
pub fn node5_world(seed: u64) -> SimBusClient {
    SimBusClient::attach(
        echo_node::world_with_node5(seed),
        NodeConfig::named("socketcand"),
    )
}

#[test]
fn realtime_bridge_puts_tcp_clients_on_the_simulated_bus() {
    let server = SocketcandServer::bind("127.0.0.1:0", "can0").unwrap();
    let addr = server.local_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let tcp = std::thread::spawn(move || {
        let mut a = Raw::connect(addr, "can0");
        let mut b = Raw::connect(addr, "can0");
        a.cmd("< send 605 4 40 0 10 0 >");
        // a sees node 5's answer (heartbeats interleave); b sees a's request and the answer.
        let mut a_got = Vec::new();
        while !a_got.iter().any(|m: &String| m.starts_with("< frame 585 ")) {
            a_got.push(a.msg());
        }
        let mut b_got = Vec::new();
        while !b_got.iter().any(|m: &String| m.starts_with("< frame 585 ")) {
            b_got.push(b.msg());
        }
        st.store(true, Ordering::Relaxed);
        (a_got, b_got)
    });
    let mut client = node5_world(9);
    let stats = serve_realtime(
        &mut client,
        &server,
        &RealtimeOptions {
            duration: Some(Duration::from_secs(10)),
            stop: Some(stop),
        },
    );
    let (a_got, b_got) = tcp.join().unwrap();
    assert!(
        a_got.iter().all(|m| !m.starts_with("< frame 605 ")),
        "no echo: {a_got:?}"
    );
    assert!(a_got.last().unwrap().ends_with(" 40001000 >"), "{a_got:?}");
    assert!(
        b_got
            .iter()
            .any(|m| m.starts_with("< frame 605 ") && m.ends_with(" 40001000 >"))
    );
    assert!(
        a_got.iter().any(|m| m.starts_with("< frame 705 ")),
        "heartbeats: {a_got:?}"
    );
    assert_eq!(stats.frames_in, 1);
    assert!(stats.frames_out >= 2);
    // Virtual time followed the wall clock (the run lasted ≥ the 30 ms handshakes) but stopped
    // long before the 10 s limit.
    let t = client.now();
    assert!(
        t > Instant::from_millis(30) && t < Instant::from_millis(10_000),
        "{t:?}"
    );
}
