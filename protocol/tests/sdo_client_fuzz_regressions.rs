//! Regressions found by the `sdo_client` fuzz target (`fuzz/fuzz_targets/sdo_client.rs`).

use protocol::cob::NodeId;
use protocol::sdo::client::{ClientConfig, ClientEvent, Mode, SdoClient};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

fn f585(b: [u8; 8]) -> CanFrame {
    CanFrame::new_standard(0x585, &b).unwrap()
}

fn out(c: &mut SdoClient) -> Vec<[u8; 8]> {
    let mut v = Vec::new();
    while let Some(f) = c.poll_transmit(&[]) {
        let mut b = [0u8; 8];
        b.copy_from_slice(f.payload());
        v.push(b);
    }
    v
}

/// The object the server serves: 21 bytes = 3 segments = one sub-block of 3.
const OBJECT: [u8; 21] = [
    1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21,
];

fn started_block_upload() -> (SdoClient, [u8; 64]) {
    let mut c = SdoClient::new(
        NodeId::new(5).unwrap(),
        ClientConfig {
            timeout: Duration::from_millis(50),
            retries: 2,
            blksize: 3,
            crc: false,
        },
    );
    let rx = [0u8; 64];
    c.upload(Instant::ZERO, 0x2000, 0, Mode::Block).unwrap();
    // Initiate block upload, blksize 3, no CRC.
    assert_eq!(out(&mut c), vec![[0xA0, 0x00, 0x20, 0x00, 0x03, 0, 0, 0]]);
    (c, rx)
}

const INIT_RESPONSE: [u8; 8] = [0xC6, 0x00, 0x20, 0x00, 21, 0, 0, 0];

fn seg(seqno: u8, last: bool, from: usize) -> [u8; 8] {
    let mut b = [0u8; 8];
    b[0] = seqno | if last { 0x80 } else { 0 };
    b[1..8].copy_from_slice(&OBJECT[from..from + 7]);
    b
}

/// Fuzzer finding (crash-017d13a2…): a late duplicate of the block upload initiate response
/// (the server answered a retried initiate twice) arrives after the client sent "start upload".
/// Its first byte 0xC6 reads as "segment 70, last"; the client acknowledged it (ackseq 0) while
/// the server was streaming, the server then resent the sub-block, the client took the resent
/// copy for the next sub-block and — without CRC — reported success with misplaced data.
#[test]
fn late_duplicate_initiate_response_is_not_acknowledged() {
    let (mut c, mut rx) = started_block_upload();
    let t = Instant::from_micros(1000);
    c.handle_frame(t, &f585(INIT_RESPONSE), &mut rx);
    assert_eq!(
        out(&mut c),
        vec![[0xA3, 0, 0, 0, 0, 0, 0, 0]],
        "start upload"
    );
    // The late duplicate: no acknowledgement may go out.
    c.handle_frame(t, &f585(INIT_RESPONSE), &mut rx);
    assert_eq!(
        out(&mut c),
        Vec::<[u8; 8]>::new(),
        "acknowledged a non-segment"
    );
    // The real sub-block follows and completes the transfer with the right data.
    c.handle_frame(t, &f585(seg(1, false, 0)), &mut rx);
    c.handle_frame(t, &f585(seg(2, false, 7)), &mut rx);
    c.handle_frame(t, &f585(seg(3, true, 14)), &mut rx);
    assert_eq!(out(&mut c), vec![[0xA2, 3, 3, 0, 0, 0, 0, 0]], "ack of 3");
    // End of block upload: 0 unused bytes, CRC 0 (not used).
    c.handle_frame(t, &f585([0xC1, 0, 0, 0, 0, 0, 0, 0]), &mut rx);
    assert_eq!(
        c.poll_event(),
        Some(ClientEvent::Uploaded {
            index: 0x2000,
            sub: 0,
            len: 21
        })
    );
    assert_eq!(&rx[..21], &OBJECT);
}

/// Sequence numbers beyond the block size, and a "last" segment at a position other than
/// the transfer's last segment (size indicated), cannot belong to the running sub-block: no
/// acknowledgement, no data stored.
#[test]
fn impossible_segments_are_ignored() {
    let (mut c, mut rx) = started_block_upload();
    let t = Instant::from_micros(1000);
    c.handle_frame(t, &f585(INIT_RESPONSE), &mut rx);
    assert_eq!(out(&mut c).len(), 1);
    for bad in [
        seg(4, false, 0),
        seg(0x7F, false, 0),
        // "last" at position 2 of a 3-segment transfer.
        seg(2, true, 0),
    ] {
        c.handle_frame(t, &f585(bad), &mut rx);
        assert_eq!(out(&mut c), Vec::<[u8; 8]>::new(), "reacted to {bad:02x?}");
    }
    assert_eq!(rx, [0u8; 64], "stored data of an impossible segment");
    assert!(c.is_busy());
}

/// Fuzzer finding (crash-1f8bada0…), the server side of the same bug: a late duplicate of the
/// block download initiate request (`0xC2 …`, the client retried) reads as "segment 66, last";
/// the server acknowledged it (ackseq 0) while the client was streaming, the client resent the
/// sub-block and — without CRC — the server committed misplaced data.
#[test]
fn server_ignores_a_late_duplicate_initiate_during_block_download() {
    use protocol::od::ObjectDictionary;
    use protocol::sdo::AbortCode;
    use protocol::sdo::server::{SdoServer, ServerConfig};

    #[derive(Default)]
    struct Od {
        stage: Vec<u8>,
        committed: Option<Vec<u8>>,
    }
    impl ObjectDictionary for Od {
        fn size(&self, _: u16, _: u8) -> Result<usize, AbortCode> {
            Ok(0)
        }
        fn read(&mut self, _: u16, _: u8, _: usize, _: &mut [u8]) -> Result<usize, AbortCode> {
            Err(AbortCode::WriteOnly)
        }
        fn begin_write(&mut self, _: u16, _: u8, _: Option<usize>) -> Result<(), AbortCode> {
            self.stage.clear();
            Ok(())
        }
        fn write(
            &mut self,
            _: u16,
            _: u8,
            offset: usize,
            data: &[u8],
            last: bool,
        ) -> Result<(), AbortCode> {
            assert_eq!(offset, self.stage.len(), "chunks in order");
            self.stage.extend_from_slice(data);
            if last {
                self.committed = Some(self.stage.clone());
            }
            Ok(())
        }
    }
    let mut s = SdoServer::new(NodeId::new(5).unwrap(), ServerConfig::default());
    let mut od = Od::default();
    let t = Instant::from_micros(1000);
    let f605 = |b: [u8; 8]| CanFrame::new_standard(0x605, &b).unwrap();
    let answers = |s: &mut SdoServer, od: &mut Od| {
        let mut v = Vec::new();
        while let Some(f) = s.poll_transmit(od) {
            v.push(f.payload().to_vec());
        }
        v
    };
    // Initiate block download of 21 bytes, no CRC.
    let init = [0xC2, 0x00, 0x20, 0x00, 21, 0, 0, 0];
    s.handle_frame(t, &f605(init), &mut od);
    assert_eq!(
        answers(&mut s, &mut od),
        vec![vec![0xA4, 0x00, 0x20, 0x00, 127, 0, 0, 0]]
    );
    // The late duplicate: no acknowledgement.
    s.handle_frame(t, &f605(init), &mut od);
    assert_eq!(
        answers(&mut s, &mut od),
        Vec::<Vec<u8>>::new(),
        "acknowledged a non-segment"
    );
    for (i, b) in [seg(1, false, 0), seg(2, false, 7), seg(3, true, 14)]
        .into_iter()
        .enumerate()
    {
        s.handle_frame(t, &f605(b), &mut od);
        let a = answers(&mut s, &mut od);
        if i < 2 {
            assert!(a.is_empty(), "{a:?}");
        } else {
            assert_eq!(a, vec![vec![0xA2, 3, 127, 0, 0, 0, 0, 0]]);
        }
    }
    // End: 0 unused bytes, CRC 0.
    s.handle_frame(t, &f605([0xC1, 0, 0, 0, 0, 0, 0, 0]), &mut od);
    assert_eq!(
        answers(&mut s, &mut od),
        vec![vec![0xA1, 0, 0, 0, 0, 0, 0, 0]]
    );
    assert_eq!(od.committed.as_deref(), Some(&OBJECT[..]));
}
