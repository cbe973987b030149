//! The SocketCAN backend against a kernel CAN interface: acceptance filters, kernel receive
//! timestamps, the own-frame echo, `CAN_ERR` frames as named bus errors, a full transmit queue
//! (`ENOBUFS`) retried, and an interface going down and up during a run.
//!
//! They run when `MODROB_VCAN` names a kernel CAN interface (`scripts/vcan-guest` sets it) and
//! FAIL if it is then missing; without the variable they pass after saying they were skipped.
//! The down/up and `ENOBUFS` tests make interfaces of their own (`ip link add … type vcan`, a
//! `tbf` qdisc with `tc`), which needs root — in the guest of `scripts/vcan-guest` they have it.

use std::process::Command;
use std::time::Duration;

use modrob_canopen::bus::socketcan::{SocketCanBus, SocketCanOptions};
use modrob_canopen::bus::{BusError, CanBus};
use protocol::wire::CanFrame;

fn vcan(test: &str) -> Option<String> {
    let Ok(iface) = std::env::var("MODROB_VCAN") else {
        eprintln!(
            "SKIPPED {test}: no kernel CAN interface (set MODROB_VCAN=vcan0, or run through scripts/vcan-guest)"
        );
        return None;
    };
    assert!(
        std::path::Path::new("/sys/class/net").join(&iface).exists(),
        "MODROB_VCAN={iface}, but there is no such interface"
    );
    Some(iface)
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A vcan interface of this test alone, deleted when dropped.
struct OwnIface(String);

impl OwnIface {
    fn new(name: &str) -> Self {
        let _ = ip(&["link", "del", "dev", name]);
        assert!(
            ip(&["link", "add", "dev", name, "type", "vcan"]) && ip(&["link", "set", name, "up"]),
            "creating {name} (needs root: run through scripts/vcan-guest)"
        );
        OwnIface(name.to_owned())
    }
}

impl Drop for OwnIface {
    fn drop(&mut self) {
        let _ = ip(&["link", "del", "dev", &self.0]);
    }
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new_standard(id, data).unwrap()
}

/// Receives until `within`, returning the frames.
fn drain(bus: &mut SocketCanBus, within: Duration) -> Vec<CanFrame> {
    let end = bus.now() + within;
    let mut out = Vec::new();
    while let Some(f) = bus.recv(end).unwrap() {
        out.push(f);
    }
    out
}

/// A filtered socket wakes only for its ids; every received frame carries the kernel's receive
/// time on the bus clock; with the echo, the sender learns when its own frame went out — and
/// never receives it as a frame.
#[test]
fn filters_timestamps_and_the_own_frame_echo() {
    let Some(iface) = vcan("filters_timestamps_and_the_own_frame_echo") else {
        return;
    };
    let mut sender = SocketCanBus::open_with(
        &iface,
        &SocketCanOptions {
            echo: true,
            ..SocketCanOptions::default()
        },
    )
    .unwrap();
    let mut filtered = SocketCanBus::open_with(
        &iface,
        &SocketCanOptions {
            filters: vec![(0x123, 0x7FF)],
            ..SocketCanOptions::default()
        },
    )
    .unwrap();
    let mut all = SocketCanBus::open(&iface).unwrap();
    assert!(
        filtered.rcvbuf() >= 2 * 130 * 1024,
        "SO_RCVBUF {} holds no block upload",
        filtered.rcvbuf()
    );
    let t0 = all.now();
    sender.send(&frame(0x456, &[1])).unwrap();
    sender.send(&frame(0x123, &[2, 3])).unwrap();
    // The receiving side reads late on purpose: the kernel time is when the frame arrived.
    std::thread::sleep(Duration::from_millis(200));
    let got = drain(&mut filtered, Duration::from_millis(100));
    assert_eq!(got, vec![frame(0x123, &[2, 3])], "filter 0x123/0x7FF");
    let got = drain(&mut all, Duration::from_millis(100));
    assert_eq!(got, vec![frame(0x456, &[1]), frame(0x123, &[2, 3])]);
    let rx = all.last_rx_time().expect("a kernel timestamp");
    let read_at = all.now();
    assert!(
        rx >= t0 && rx + Duration::from_millis(150) <= read_at,
        "kernel time {rx:?} is not the arrival (sent after {t0:?}, read at {read_at:?})"
    );
    assert!(
        drain(&mut sender, Duration::from_millis(50)).is_empty(),
        "own frames are never returned by recv"
    );
    let (at, echoed) = sender.last_echo().expect("the echo of our frames");
    assert_eq!(echoed, frame(0x123, &[2, 3]));
    assert!(at <= sender.now());
}

/// Error frames from the kernel (`CAN_ERR_FLAG`) are named bus errors: bus-off is
/// `BusError::BusOff`, a missing ACK `BusError::ErrorFrame` saying so.
#[test]
fn can_err_frames_surface_as_named_bus_errors() {
    let Some(iface) = vcan("can_err_frames_surface_as_named_bus_errors") else {
        return;
    };
    use socketcan::{EmbeddedFrame, Socket};
    let mut bus = SocketCanBus::open(&iface).unwrap();
    let raw = socketcan::CanSocket::open(&iface).unwrap();
    // CAN_ERR_BUSOFF = 0x40, CAN_ERR_ACK = 0x20 (linux/can/error.h).
    let busoff = socketcan::CanErrorFrame::new_error(0x40, &[]).unwrap();
    raw.write_frame(&busoff).unwrap();
    let e = bus.recv(bus.now() + Duration::from_secs(2)).unwrap_err();
    assert!(matches!(e, BusError::BusOff), "{e}");
    let ack = socketcan::CanErrorFrame::new_error(0x20, &[]).unwrap();
    raw.write_frame(&ack).unwrap();
    let e = bus.recv(bus.now() + Duration::from_secs(2)).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, BusError::ErrorFrame { .. })
            && msg.starts_with(&format!("socketcan {iface}: CAN error frame:"))
            && msg.to_lowercase().contains("ack"),
        "{msg}"
    );
    // A data frame after them is received as usual.
    raw.write_frame(
        &socketcan::CanFrame::new(socketcan::StandardId::new(0x77).unwrap(), &[7]).unwrap(),
    )
    .unwrap();
    assert_eq!(
        bus.recv(bus.now() + Duration::from_secs(2)).unwrap(),
        Some(frame(0x77, &[7]))
    );
}

/// An interface that goes down during a run: sending is `BusError::InterfaceDown` naming it,
/// opening it is the same error; once it is up again the same socket carries frames.
#[test]
fn an_interface_down_is_named_and_the_run_recovers_when_it_is_up() {
    if vcan("an_interface_down_is_named").is_none() {
        return;
    }
    let own = OwnIface::new("mrdown0");
    let mut bus = SocketCanBus::open(&own.0).unwrap();
    let mut peer = SocketCanBus::open(&own.0).unwrap();
    bus.send(&frame(0x10, &[1])).unwrap();
    assert_eq!(
        drain(&mut peer, Duration::from_millis(100)),
        vec![frame(0x10, &[1])]
    );
    assert!(ip(&["link", "set", &own.0, "down"]));
    let e = bus.send(&frame(0x10, &[2])).unwrap_err();
    assert!(
        matches!(&e, BusError::InterfaceDown { iface } if iface == "mrdown0")
            && e.to_string().contains("ip link set mrdown0 up"),
        "{e}"
    );
    let e = SocketCanBus::open(&own.0).err().expect("down");
    assert!(matches!(&e, BusError::InterfaceDown { .. }), "{e}");
    // The receiving socket hears of it too (ENETDOWN), once.
    let r = peer.recv(peer.now() + Duration::from_millis(100));
    assert!(
        matches!(r, Err(BusError::InterfaceDown { .. }) | Ok(None)),
        "{r:?}"
    );
    assert!(ip(&["link", "set", &own.0, "up"]));
    bus.send(&frame(0x10, &[3])).unwrap();
    assert_eq!(
        drain(&mut peer, Duration::from_millis(200)),
        vec![frame(0x10, &[3])]
    );
}

/// A full transmit queue (`ENOBUFS` from a qdisc that drains slowly, as a real adapter's queue
/// does when the bus is busy) is retried: 200 frames sent back to back through a queue of a few
/// frames all go out, in order, none reported as an error — while a plain socket writing the
/// same burst does get `ENOBUFS` (so the queue really was full).
#[test]
fn enobufs_on_a_full_transmit_queue_is_retried_not_fatal() {
    if vcan("enobufs_on_a_full_transmit_queue").is_none() {
        return;
    }
    use socketcan::{EmbeddedFrame, Socket};
    let own = OwnIface::new("mrfull0");
    let _ = Command::new("modprobe").arg("sch_tbf").status();
    // ~7800 frames/s (16-byte skbs at 1 Mbit/s), room for about 6 frames.
    let ok = Command::new("tc")
        .args([
            "qdisc", "add", "dev", &own.0, "root", "tbf", "rate", "1mbit", "burst", "100", "limit",
            "100",
        ])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "tc qdisc add … tbf (module sch_tbf)");
    let raw = socketcan::CanSocket::open(&own.0).unwrap();
    let plain = socketcan::CanFrame::new(socketcan::StandardId::new(0x200).unwrap(), &[0]).unwrap();
    let enobufs = (0..200)
        .filter(|_| {
            raw.write_frame(&plain)
                .is_err_and(|e| e.raw_os_error() == Some(libc::ENOBUFS))
        })
        .count();
    assert!(
        enobufs > 0,
        "the qdisc never reported ENOBUFS: the test proves nothing"
    );
    std::thread::sleep(Duration::from_millis(200));
    let mut bus = SocketCanBus::open(&own.0).unwrap();
    let mut peer = SocketCanBus::open_with(
        &own.0,
        &SocketCanOptions {
            filters: vec![(0x100, 0x7FF)],
            ..SocketCanOptions::default()
        },
    )
    .unwrap();
    for k in 0..200u16 {
        bus.send(&frame(0x100, &k.to_le_bytes()))
            .unwrap_or_else(|e| panic!("frame {k}: {e}"));
    }
    let got = drain(&mut peer, Duration::from_millis(500));
    let want: Vec<CanFrame> = (0..200u16)
        .map(|k| frame(0x100, &k.to_le_bytes()))
        .collect();
    assert_eq!(got, want);
    eprintln!("plain socket: {enobufs} of 200 writes ENOBUFS; SocketCanBus: 200 of 200 sent");
}
