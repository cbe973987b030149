//! candump log format: exact text, round trip, clear errors.

use embedded_can::{ExtendedId, Frame, StandardId};
use protocol::time::Instant;
use protocol::wire::CanFrame;
use sim::trace::{CandumpWriter, format_line, parse_line, parse_log};

#[test]
fn exact_text() {
    let mut s = String::new();
    let fr = CanFrame::new_standard(0x605, &[0x40, 0x00, 0x20, 0, 0, 0, 0, 0]).unwrap();
    format_line(&mut s, Instant::from_micros(1234), "can0", &fr);
    assert_eq!(s, "(0.001234) can0 605#4000200000000000");
    s.clear();
    let ext = CanFrame::new(ExtendedId::new(0x1ABC_DEF0).unwrap(), &[0xab]).unwrap();
    format_line(&mut s, Instant::from_micros(12_000_001), "can0", &ext);
    assert_eq!(s, "(12.000001) can0 1ABCDEF0#AB");
    s.clear();
    let empty = CanFrame::new_standard(0x000, &[]).unwrap();
    format_line(&mut s, Instant::ZERO, "can0", &empty);
    assert_eq!(s, "(0.000000) can0 000#");
    s.clear();
    let rtr = CanFrame::new_remote(StandardId::new(0x701).unwrap(), 1).unwrap();
    format_line(&mut s, Instant::ZERO, "can0", &rtr);
    assert_eq!(s, "(0.000000) can0 701#R1");
}

#[test]
fn round_trip() {
    let frames = [
        CanFrame::new_standard(0x7FF, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(),
        CanFrame::new_standard(0x080, &[]).unwrap(),
        CanFrame::new(ExtendedId::new(0x1FFF_FFFF).unwrap(), &[0xFF; 3]).unwrap(),
        CanFrame::new_remote(StandardId::new(0x123).unwrap(), 0).unwrap(),
    ];
    let mut w = CandumpWriter::new(Vec::new(), "can0");
    for (i, fr) in frames.iter().enumerate() {
        w.write(Instant::from_micros(i as u64 * 1_500_001), fr)
            .unwrap();
    }
    let text = String::from_utf8(w.into_inner()).unwrap();
    let back = parse_log(&text).unwrap();
    assert_eq!(back.len(), 4);
    for (i, (e, fr)) in back.iter().zip(&frames).enumerate() {
        assert_eq!(e.frame, *fr);
        assert_eq!(e.channel, "can0");
        assert_eq!(e.time, Instant::from_micros(i as u64 * 1_500_001));
    }
}

#[test]
fn parses_can_utils_output_variants() {
    // candump -l writes 6 fractional digits; other tools write more. Lower-case hex is accepted.
    let e = parse_line("(1765583000.123456789) vcan0 18daf110#0102").unwrap();
    assert_eq!(e.time.as_micros(), 1_765_583_000_123_456);
    assert_eq!(e.channel, "vcan0");
    assert_eq!(e.frame.raw_id(), 0x18DA_F110);
    assert!(e.frame.is_extended());
    assert_eq!(e.frame.payload(), &[1, 2]);
}

#[test]
fn errors_name_line_and_column() {
    let e = parse_log("(0.000001) can0 123#00\n(0.000002) can0 123#0G\n").unwrap_err();
    // `(0.000002) can0 123#` is 20 characters: the bad byte starts at column 21.
    assert_eq!((e.line, e.column), (2, 21));
    assert!(e.what.contains("'0G'"), "{e}");
    assert!(
        parse_line("(0.1) can0 12#00")
            .unwrap_err()
            .what
            .contains("2 digits"),
        "id width"
    );
    assert!(
        parse_line("(0.1) can0 800#")
            .unwrap_err()
            .what
            .contains("0x7FF")
    );
    assert!(
        parse_line("(0.1) can0 123#001")
            .unwrap_err()
            .what
            .contains("contiguous")
    );
    assert!(
        parse_line("0.1 can0 123#00")
            .unwrap_err()
            .what
            .contains("'('")
    );
    assert!(parse_line("(0.1) can0 123#000102030405060708").is_err());
}
