//! Known-answer bit lengths and bit times.
//!
//! Expected lengths were derived by hand (derivations below) and cross-checked with an
//! independent Python bit-level model of ISO 11898-1 (not this crate's code).

use embedded_can::{ExtendedId, Frame, StandardId};
use protocol::time::Instant;
use protocol::wire::CanFrame;
use sim::bus::{BusConfig, NodeConfig, SimBus, frame_bits};

fn std_frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new_standard(id, data).unwrap()
}

#[test]
fn id0_no_data_has_6_stuff_bits() {
    // SOF, 11 id bits, RTR, IDE, r0, DLC=0000 are 19 zeros and the CRC of zeros is 0: 34 zero
    // bits. A stuff bit follows original bits 5, 10, …, 30 → 6 stuff bits.
    // 34 + 6 + 13 (CRC del, ACK, ACK del, EOF 7, IFS 3) = 53.
    let b = frame_bits(&std_frame(0x000, &[]));
    assert_eq!((b.stuff_bits, b.stuffed_through_crc, b.total), (6, 40, 53));
}

#[test]
fn id0_eight_zero_bytes_has_16_stuff_bits() {
    // 15 zeros (SOF..r0) → stuff after 5, 10, 15 (3). DLC = 1000: the '1' follows a stuffed '1';
    // then 3 + 64 = 67 zeros → 13 stuff bits, 2 zeros left over. CRC = 0x145B =
    // 001010001011011: 2 + 2 leading zeros = 4 < 5, then no run reaches 5 → 16 stuff bits.
    // 98 + 16 + 13 = 127.
    let b = frame_bits(&std_frame(0x000, &[0; 8]));
    assert_eq!((b.stuff_bits, b.total), (16, 127));
}

#[test]
fn more_known_answers() {
    // 0x7FF, DLC 0: 0 11111|s0 111111 → stuff after 5 ones, then after 5 more; 34 bits, 3 stuff.
    assert_eq!(frame_bits(&std_frame(0x7FF, &[])).total, 50);
    // An SDO upload request 605#4000200000000000: 14 stuff bits, 125 bits.
    assert_eq!(
        frame_bits(&std_frame(0x605, &[0x40, 0, 0x20, 0, 0, 0, 0, 0])).total,
        125
    );
    assert_eq!(
        frame_bits(&std_frame(0x123, &[0x11, 0x22, 0x33, 0x44])).total,
        80
    );
    // Extended 18DAF110, 8 × 0xAA: 118 bits before stuffing, 1 stuff bit.
    let ext = CanFrame::new(ExtendedId::new(0x18DA_F110).unwrap(), &[0xAA; 8]).unwrap();
    assert_eq!(frame_bits(&ext).total, 132);
    // Remote 0x555, DLC 8: no data field.
    let rtr = CanFrame::new_remote(StandardId::new(0x555).unwrap(), 8).unwrap();
    assert_eq!(frame_bits(&rtr).total, 48);
}

/// Delivery time of one frame sent at t = 0 on an idle bus at `bit_rate`.
fn delivery_time(bit_rate: u32, frame: &CanFrame) -> Instant {
    let mut bus = SimBus::new(BusConfig { bit_rate }, 1);
    let a = bus.attach(NodeConfig::default());
    let b = bus.attach(NodeConfig::default());
    bus.enable_trace();
    bus.try_transmit(a, frame).unwrap();
    bus.run_until(Instant::from_millis(10));
    assert_eq!(bus.receive(b), Ok(Some(*frame)));
    let t = bus.take_trace();
    assert_eq!(t.len(), 1);
    t[0].time
}

#[test]
fn bit_time_follows_bit_rate() {
    let f = std_frame(0x000, &[]); // 53 bits
    assert_eq!(delivery_time(1_000_000, &f), Instant::from_micros(53));
    assert_eq!(delivery_time(500_000, &f), Instant::from_micros(106));
    assert_eq!(delivery_time(125_000, &f), Instant::from_micros(424));
    // 800 kbit/s: 1.25 µs per bit, 66.25 µs → reported rounded up to 67 µs.
    assert_eq!(delivery_time(800_000, &f), Instant::from_micros(67));
}

#[test]
fn back_to_back_frames_and_load() {
    let mut bus = SimBus::new(BusConfig::default(), 1);
    let a = bus.attach(NodeConfig::default());
    let _b = bus.attach(NodeConfig::default());
    bus.enable_trace();
    for _ in 0..3 {
        bus.try_transmit(a, &std_frame(0x000, &[])).unwrap();
    }
    bus.run_until(Instant::from_micros(1000));
    let times: Vec<u64> = bus
        .take_trace()
        .iter()
        .map(|t| t.time.as_micros())
        .collect();
    assert_eq!(times, vec![53, 106, 159]);
    let s = bus.stats();
    assert_eq!((s.frames, s.busy_bits, s.busy_ns), (3, 159, 159_000));
    let load = s.load(core::time::Duration::from_micros(318));
    assert!((load - 0.5).abs() < 1e-12, "{load}");
}
