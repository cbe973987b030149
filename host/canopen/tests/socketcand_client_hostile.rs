//! The socketcand client backend (`modrob_canopen::bus::socketcand`) against a hostile server: garbage
//! outside `< … >` and over-long elements cost O(n) once and no memory (issue 13, item 6).

use std::io::{Read, Write};
use std::net::TcpListener;
use std::time::Duration as StdDuration;

use modrob_canopen::bus::CanBus;
use modrob_canopen::bus::socketcand::SocketcandBus;
use protocol::time::Duration;

/// Resident memory of this process, bytes.
fn rss() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().strip_suffix("kB"))
        .and_then(|v| v.trim().parse::<u64>().ok())
        .unwrap()
        * 1024
}

/// A server that does the handshake, then sends `after` (in 64 kB writes) and waits for the
/// client to hang up.
fn hostile_server(after: Vec<u8>) -> (u16, std::thread::JoinHandle<()>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    let t = std::thread::spawn(move || {
        let (mut s, _) = l.accept().unwrap();
        s.set_read_timeout(Some(StdDuration::from_secs(10)))
            .unwrap();
        let mut got = Vec::new();
        let mut expect = |s: &mut std::net::TcpStream, want: &str| {
            while !String::from_utf8_lossy(&got).contains(want) {
                let mut b = [0u8; 256];
                let n = s.read(&mut b).unwrap();
                assert!(n > 0, "client hung up during the handshake");
                got.extend_from_slice(&b[..n]);
            }
            got.clear();
        };
        s.write_all(b"< hi >").unwrap();
        expect(&mut s, "< open can0 >");
        s.write_all(b"< ok >").unwrap();
        expect(&mut s, "< rawmode >");
        s.write_all(b"< ok >").unwrap();
        for c in after.chunks(1 << 16) {
            if s.write_all(c).is_err() {
                return;
            }
        }
        // Until the client hangs up (read → 0). What it sends meanwhile — `< ownframes >`, which
        // this server, like a real socketcand without modrob's extension, leaves unanswered — is
        // read and dropped: closing with unread input would reset the connection and discard
        // what the client has not read yet.
        let mut b = [0u8; 64];
        while matches!(s.read(&mut b), Ok(n) if n > 0) {}
    });
    (port, t)
}

#[test]
fn garbage_without_brackets_is_discarded_as_it_arrives() {
    // 16 MB without '<', then one frame.
    let mut after = vec![b'A'; 16 << 20];
    after.extend_from_slice(b"< frame 123 0.000000 AB >");
    let (port, server) = hostile_server(after);
    let mut bus = SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
    let rss0 = rss();
    let t0 = std::time::Instant::now();
    let f = bus
        .recv(bus.now() + Duration::from_secs(5))
        .unwrap()
        .expect("the frame after the garbage within 5 s");
    let wall = t0.elapsed();
    let grown = rss().saturating_sub(rss0);
    eprintln!("16 MB of garbage: {wall:?}, RSS +{} kB", grown / 1024);
    assert_eq!(f.cob_id(), Some(0x123));
    assert_eq!(f.payload(), &[0xAB]);
    // The server's 16 MB copy is allocated before `rss0`; the client must keep none of it.
    assert!(grown < 4 << 20, "RSS grew by {grown} bytes");
    drop(bus);
    server.join().unwrap();
}

#[test]
fn an_over_long_element_is_refused_even_if_it_holds_a_frame() {
    // A valid frame padded past 128 bytes: refused; the next one is received.
    let mut after = format!("< frame 111 0.000000 01{} >", " ".repeat(200)).into_bytes();
    after.extend_from_slice(b"< frame 222 0.000000 02 >");
    let (port, server) = hostile_server(after);
    let mut bus = SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
    let f = bus
        .recv(bus.now() + Duration::from_secs(5))
        .unwrap()
        .expect("a frame within 5 s");
    assert_eq!(
        f.cob_id(),
        Some(0x222),
        "the over-long element was accepted"
    );
    drop(bus);
    server.join().unwrap();
}
