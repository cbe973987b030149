//! The SDO client against a hostile server that floods the server's channel (0x580 + node) with
//! frames the client ignores: the transfer still ends at its timeout, never keeps running.

use embedded_can::Frame;
use proptest::prelude::*;
use protocol::cob::NodeId;
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

const NODE: u8 = 5;
const INDEX: u16 = 0x2000;

fn frame(b: [u8; 8]) -> CanFrame {
    CanFrame::new_standard(0x580 + u16::from(NODE), &b).unwrap()
}

/// The correct answer to the client's initiate request `req` (block or segmented upload of
/// `INDEX`:0, `size` bytes), if `req` is one.
fn initiate_answer(req: &[u8], size: u32) -> Option<[u8; 8]> {
    let s = size.to_le_bytes();
    let [lo, hi] = INDEX.to_le_bytes();
    match req.first()? {
        // block upload initiate → server: block upload, CRC, size indicated
        0xA4 => Some([0xC6, lo, hi, 0, s[0], s[1], s[2], s[3]]),
        // initiate upload → server: segmented, size indicated
        0x40 => Some([0x41, lo, hi, 0, s[0], s[1], s[2], s[3]]),
        _ => None,
    }
}

/// Runs an upload of `INDEX`:0 against a server that answers every initiate correctly (size
/// `size`) and otherwise sends `junk(k)` every `period`; returns the final event and when it
/// came, or `None` if the client was still busy after `give_up` of virtual time.
fn flood(
    cfg: ClientConfig,
    mode: Mode,
    size: u32,
    capacity: usize,
    period: Duration,
    give_up: Duration,
    mut junk: impl FnMut(u64) -> [u8; 8],
) -> Option<(ClientEvent, Instant)> {
    let node = NodeId::new(NODE).unwrap();
    let mut c = SdoClient::new(node, cfg);
    let mut rx = vec![0u8; capacity];
    let mut now = Instant::ZERO;
    c.upload(now, INDEX, 0, mode).unwrap();
    let mut k = 0u64;
    let end = Instant::ZERO + give_up;
    while now < end {
        let mut answers = Vec::new();
        while let Some(f) = c.poll_transmit(&[]) {
            answers.extend(initiate_answer(f.data(), size));
        }
        let next = now + period;
        if let Some(d) = c.poll_timeout()
            && d <= next
        {
            now = d;
            c.handle_timeout(now);
        } else {
            now = next;
            if answers.is_empty() {
                c.handle_frame(now, &frame(junk(k)), &mut rx);
                k += 1;
            } else {
                for a in answers {
                    c.handle_frame(now, &frame(a), &mut rx);
                }
            }
        }
        while let Some(ev) = c.poll_event() {
            if matches!(
                ev,
                ClientEvent::Failed { .. }
                    | ClientEvent::Uploaded { .. }
                    | ClientEvent::Downloaded { .. }
            ) {
                return Some((ev, now));
            }
        }
    }
    None
}

fn timed_out() -> ClientEvent {
    ClientEvent::Failed {
        index: INDEX,
        sub: 0,
        error: ClientError::LocalAbort(AbortCode::Timeout),
    }
}

/// Block segments out of sequence (seqno 5, never the expected 1) every millisecond: each
/// attempt ends one timeout after the server's last valid frame (its initiate answer), so the
/// whole transfer fails after (retries + 1) timeouts — on the old client it never ended.
#[test]
fn out_of_sequence_block_segments_do_not_keep_a_block_upload_alive() {
    let cfg = ClientConfig::default();
    let r = flood(
        cfg,
        Mode::Block,
        100,
        256,
        Duration::from_millis(1),
        Duration::from_secs(60),
        |_| [0x05, 1, 2, 3, 4, 5, 6, 7],
    );
    let (ev, at) = r.expect("the block upload was still running after 60 s of junk");
    assert_eq!(ev, timed_out());
    // 3 attempts: initiate answered 1 ms after each start, then 300 ms without progress.
    assert_eq!(at, Instant::from_millis(3 * 301));
}

/// Stale initiate answers for another object (ignored by the client) every millisecond during a
/// segmented upload: the transfer times out, not never.
#[test]
fn stale_answers_do_not_keep_a_segmented_upload_alive() {
    let cfg = ClientConfig::default();
    let r = flood(
        cfg,
        Mode::Segmented,
        100,
        256,
        Duration::from_millis(1),
        Duration::from_secs(60),
        |_| [0x41, 0x00, 0x10, 0x00, 4, 0, 0, 0],
    );
    let (ev, at) = r.expect("the segmented upload was still running after 60 s of junk");
    assert_eq!(ev, timed_out());
    assert_eq!(at, Instant::from_millis(3 * 301));
}

/// A server that does answer in sequence but with empty segments (toggle alternating, 0 bytes,
/// never the last) makes formal progress forever; the attempt's total bound ends it:
/// `timeout × (segments_for(100) + 3)` = 300 ms × 18 per attempt.
#[test]
fn empty_segments_are_bounded_by_the_attempt_limit() {
    let cfg = ClientConfig::default();
    let node = NodeId::new(NODE).unwrap();
    let mut c = SdoClient::new(node, cfg);
    let mut rx = [0u8; 256];
    let mut now = Instant::ZERO;
    c.upload(now, INDEX, 0, Mode::Segmented).unwrap();
    let mut result = None;
    let end = Instant::from_millis(600_000);
    while now < end && result.is_none() {
        let mut reply = None;
        while let Some(f) = c.poll_transmit(&[]) {
            let d = f.data();
            reply = match d[0] {
                0x40 => initiate_answer(d, 100),
                // upload segment request (toggle in bit 4) → empty, not last, same toggle
                0x60 | 0x70 => Some([(d[0] & 0x10) | 0x0E, 0, 0, 0, 0, 0, 0, 0]),
                _ => None,
            };
        }
        let next = now + Duration::from_millis(250);
        match (c.poll_timeout(), reply) {
            (Some(d), _) if d <= next => {
                now = d;
                c.handle_timeout(now);
            }
            (_, Some(r)) => {
                now = next;
                c.handle_frame(now, &frame(r), &mut rx);
            }
            (_, None) => now = next,
        }
        while let Some(ev) = c.poll_event() {
            if matches!(
                ev,
                ClientEvent::Failed { .. } | ClientEvent::Uploaded { .. }
            ) {
                result = Some((ev, now));
            }
        }
    }
    let (ev, at) = result.expect("the segmented upload of empty segments never ended");
    assert_eq!(ev, timed_out());
    // Each attempt: 300 ms × (15 + 3) = 5.4 s after it started.
    assert_eq!(at, Instant::from_millis(3 * 5_400));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Any flood of frames on the server's channel after a correct initiate answer: the upload
    /// ends (uploaded, aborted or timed out) within (retries + 1) attempts of at most
    /// `timeout × (segments_for(capacity) + 3)` each (capacity 64 bytes: 10 segments).
    #[test]
    fn any_flood_ends_within_the_bound(
        block in any::<bool>(),
        frames in proptest::collection::vec(any::<[u8; 8]>(), 1..32),
        period_us in 100u64..5_000,
    ) {
        let cfg = ClientConfig::default();
        let mode = if block { Mode::Block } else { Mode::Segmented };
        let bound = Duration::from_millis(3 * 300 * (10 + 3));
        let r = flood(cfg, mode, 64, 64, Duration::from_micros(period_us), bound * 2, |k| {
            frames[(k % frames.len() as u64) as usize]
        });
        let (_, at) = r.expect("the upload did not end within twice its bound");
        prop_assert!(at <= Instant::ZERO + bound, "ended at {at:?}, bound {bound:?}");
    }
}

/// Block segments of an earlier attempt arriving after the client restarted (its abort crossed
/// the server's stream) are ignored: the new attempt goes on and succeeds.
#[test]
fn stale_segments_after_a_retry_do_not_abort_the_new_attempt() {
    let node = NodeId::new(NODE).unwrap();
    let mut c = SdoClient::new(node, ClientConfig::default());
    let mut rx = [0u8; 64];
    let t = Instant::ZERO;
    c.upload(t, INDEX, 0, Mode::Block).unwrap();
    assert_eq!(c.poll_transmit(&[]).unwrap().data()[0], 0xA4);
    // No answer: timeout, abort, new initiate.
    let t = c.poll_timeout().unwrap();
    c.handle_timeout(t);
    assert!(matches!(c.poll_event(), Some(ClientEvent::Retrying { .. })));
    assert_eq!(c.poll_transmit(&[]).unwrap().data()[0], 0x80);
    assert_eq!(c.poll_transmit(&[]).unwrap().data()[0], 0xA4);
    // A stale segment of the old attempt, then the answer to the new initiate.
    c.handle_frame(t, &frame([0x05, 1, 2, 3, 4, 5, 6, 7]), &mut rx);
    assert_eq!(c.poll_event(), None, "the stale segment ended the attempt");
    c.handle_frame(t, &frame(initiate_answer(&[0xA4], 3).unwrap()), &mut rx);
    assert_eq!(c.poll_transmit(&[]).unwrap().data()[0], 0xA3);
    c.handle_frame(t, &frame([0x81, 9, 8, 7, 0, 0, 0, 0]), &mut rx);
    assert_eq!(c.poll_transmit(&[]).unwrap().data()[..3], [0xA2, 1, 127]);
    // End: 4 of 7 bytes unused (n = 4 → bits 4..2 = 100), CRC of [9, 8, 7].
    let crc = protocol::crc16::checksum(&[9, 8, 7]).to_le_bytes();
    c.handle_frame(
        t,
        &frame([0xC1 | (4 << 2), crc[0], crc[1], 0, 0, 0, 0, 0]),
        &mut rx,
    );
    assert_eq!(
        c.poll_event(),
        Some(ClientEvent::Uploaded {
            index: INDEX,
            sub: 0,
            len: 3
        })
    );
    assert_eq!(rx[..3], [9, 8, 7]);
}
