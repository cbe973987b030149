//! socketcand text parsing, both ends: the bounded element scanner (`protocol::socketcand`), the
//! server's `send` parser (`sim::socketcand::parse_send`) and the client's frame parser
//! (`modrob_canopen::bus::socketcand::parse_frame_msg`), over arbitrary bytes.
//!
//! Input: `[stride, f0, f1, …, rest…]`: the first 16 bytes also describe one frame for the round
//! trips; the whole input is the byte stream.
//! Asserts: no panic; every element is at most `MAX_ELEMENT − 2` bytes and holds no bracket;
//! cutting the stream into chunks of `stride` bytes gives the same elements and refusals as
//! feeding it whole; every frame either parser accepts formats back to a line that parses to the
//! same frame (server `< frame >` line → client parser, client `< send >` line → server parser);
//! the frame described by the input makes that round trip too.
#![no_main]

use embedded_can::{ExtendedId, Frame, Id, StandardId};
use modrob_canopen::bus::socketcand::{format_send, parse_frame_msg};
use libfuzzer_sys::fuzz_target;
use protocol::socketcand::{MAX_ELEMENT, Piece, Scanner};
use protocol::wire::CanFrame;
use sim::socketcand::{format_frame, parse_send};

#[derive(Debug, PartialEq, Eq)]
enum P {
    E(Vec<u8>),
    TooLong,
}

fn pieces(data: &[u8], stride: usize) -> Vec<P> {
    let mut s = Scanner::new();
    let mut out = Vec::new();
    for c in data.chunks(stride.max(1)) {
        s.feed(c, |p| {
            out.push(match p {
                Piece::Element(e) => P::E(e.to_vec()),
                Piece::TooLong => P::TooLong,
            })
        });
    }
    out
}

/// The server's parse of one client element, as `serve_client` does it.
fn server_parse(inner: &[u8]) -> Option<CanFrame> {
    let text = String::from_utf8_lossy(inner);
    let words: Vec<&str> = text.split_whitespace().collect();
    match words.as_slice() {
        ["send", rest @ ..] => parse_send(rest).ok(),
        _ => None,
    }
}

/// One line through a fresh scanner: the single element it contains.
fn rescan(line: &str) -> Vec<u8> {
    let p = pieces(line.as_bytes(), line.len());
    match p.as_slice() {
        [P::E(e)] => e.clone(),
        other => panic!("formatted line {line:?} scanned as {other:?}"),
    }
}

fn round_trip(f: &CanFrame, ts: std::time::Duration) {
    let line = format_frame(f, ts);
    assert!(line.len() <= MAX_ELEMENT, "server line too long: {line}");
    let inner = rescan(&line);
    let back = parse_frame_msg(&format!("<{}>", String::from_utf8_lossy(&inner)));
    assert_eq!(back.as_ref(), Some(f), "server line {line:?}");
    let mut send = String::new();
    format_send(f, &mut send);
    assert!(send.len() <= MAX_ELEMENT, "client line too long: {send}");
    let inner = rescan(&send);
    assert_eq!(
        server_parse(&inner).as_ref(),
        Some(f),
        "client line {send:?}"
    );
}

fuzz_target!(|data: &[u8]| {
    let Some((&stride, _)) = data.split_first() else {
        return;
    };
    let whole = pieces(data, data.len());
    let chunked = pieces(data, usize::from(stride));
    assert_eq!(
        whole, chunked,
        "chunking changed the elements (stride {stride})"
    );
    for p in &whole {
        let P::E(e) = p else { continue };
        assert!(e.len() <= MAX_ELEMENT - 2, "element of {} bytes", e.len());
        assert!(!e.iter().any(|&c| c == b'<' || c == b'>'));
        if let Some(f) = server_parse(e) {
            round_trip(&f, std::time::Duration::from_micros(u64::from(stride)));
        }
        if let Some(f) = parse_frame_msg(&format!("<{}>", String::from_utf8_lossy(e))) {
            round_trip(&f, std::time::Duration::new(u64::MAX, 999_999_999));
        }
    }
    // The frame the first bytes describe.
    if data.len() >= 16 {
        let raw = u32::from_le_bytes([data[1], data[2], data[3], data[4]]);
        let id = if data[5] & 1 != 0 {
            ExtendedId::new(raw & 0x1FFF_FFFF).map(Id::Extended)
        } else {
            StandardId::new((raw & 0x7FF) as u16).map(Id::Standard)
        };
        let len = usize::from(data[6] % 9);
        if let Some(f) = id.and_then(|id| CanFrame::new(id, &data[7..7 + len])) {
            let ts = std::time::Duration::from_micros(u64::from_le_bytes([
                data[8], data[9], data[10], data[11], data[12], data[13], data[14], data[15],
            ]));
            round_trip(&f, ts);
        }
    }
});
