//! SDO client ↔ server over an in-memory link with virtual time and seeded frame loss.

use embedded_can::Frame;
use protocol::cob::NodeId;
use protocol::od::ObjectDictionary;
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use protocol::sdo::server::{SdoServer, ServerConfig};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::bit_time::frame_bits;
use protocol::wire::sdo::{BlockSegment, SdoResponse};

const DOMAIN: u16 = 0x2000;
const MAX_DOMAIN: usize = 2048;

/// A small dictionary: 0x1000 U32 ro, 0x2000 DOMAIN rw (staged, rejects data starting with 0xEE),
/// 0x2001 U16 rw, 0x2002 U8 wo.
struct TestOd {
    domain: Vec<u8>,
    stage: Vec<u8>,
    staging: bool,
    u16val: u16,
    commits: usize,
}

impl TestOd {
    fn new(domain: Vec<u8>) -> Self {
        TestOd {
            domain,
            stage: Vec::new(),
            staging: false,
            u16val: 0x1234,
            commits: 0,
        }
    }
}

impl ObjectDictionary for TestOd {
    fn size(&self, index: u16, sub: u8) -> Result<usize, AbortCode> {
        match (index, sub) {
            (0x1000, 0) => Ok(4),
            (DOMAIN, 0) => Ok(self.domain.len()),
            (0x2001, 0) => Ok(2),
            (0x2002, 0) => Err(AbortCode::WriteOnly),
            (0x1000 | 0x2000 | 0x2001 | 0x2002, _) => Err(AbortCode::NoSubIndex),
            _ => Err(AbortCode::NoObject),
        }
    }

    fn read(
        &mut self,
        index: u16,
        sub: u8,
        offset: usize,
        buf: &mut [u8],
    ) -> Result<usize, AbortCode> {
        let v: Vec<u8> = match (index, sub) {
            (0x1000, 0) => 0x0002_0192u32.to_le_bytes().to_vec(),
            (DOMAIN, 0) => self.domain.clone(),
            (0x2001, 0) => self.u16val.to_le_bytes().to_vec(),
            _ => return Err(self.size(index, sub).err().unwrap_or(AbortCode::General)),
        };
        let n = v.len().saturating_sub(offset).min(buf.len());
        buf[..n].copy_from_slice(&v[offset..offset + n]);
        Ok(n)
    }

    fn begin_write(&mut self, index: u16, sub: u8, size: Option<usize>) -> Result<(), AbortCode> {
        match (index, sub) {
            (0x1000, 0) => Err(AbortCode::ReadOnly),
            (DOMAIN, 0) if size.is_some_and(|s| s > MAX_DOMAIN) => Err(AbortCode::OutOfMemory),
            (DOMAIN, 0) => {
                self.stage.clear();
                self.staging = true;
                Ok(())
            }
            (0x2001, 0) | (0x2002, 0) => match size {
                Some(n) if n != if index == 0x2001 { 2 } else { 1 } => {
                    Err(AbortCode::LengthMismatch)
                }
                _ => Ok(()),
            },
            _ => self.size(index, sub).map(|_| ()),
        }
    }

    fn write(
        &mut self,
        index: u16,
        sub: u8,
        offset: usize,
        data: &[u8],
        last: bool,
    ) -> Result<(), AbortCode> {
        match (index, sub) {
            (DOMAIN, 0) => {
                assert!(self.staging, "write without begin_write");
                assert_eq!(offset, self.stage.len(), "chunks must arrive in order");
                if self.stage.len() + data.len() > MAX_DOMAIN {
                    return Err(AbortCode::OutOfMemory);
                }
                self.stage.extend_from_slice(data);
                if last {
                    self.staging = false;
                    if self.stage.first() == Some(&0xEE) {
                        return Err(AbortCode::InvalidValue);
                    }
                    self.domain = std::mem::take(&mut self.stage);
                    self.commits += 1;
                }
                Ok(())
            }
            (0x2001, 0) => {
                let b: [u8; 2] = data.try_into().map_err(|_| AbortCode::LengthMismatch)?;
                self.u16val = u16::from_le_bytes(b);
                Ok(())
            }
            (0x2002, 0) => Ok(()),
            (0x1000, 0) => Err(AbortCode::ReadOnly),
            _ => Err(AbortCode::NoObject),
        }
    }

    fn abort_write(&mut self, _index: u16, _sub: u8) {
        self.stage.clear();
        self.staging = false;
    }
}

/// xorshift64* — the test's own seeded PRNG.
struct XorShift(u64);
impl XorShift {
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
}

/// Link statistics of one transfer.
#[derive(Default, Debug)]
struct Stats {
    c2s: usize,
    s2c: usize,
    lost: usize,
    bits_exact: u64,
    bits_worst: u64,
}

/// Changes a frame's bytes in flight.
type Mutator = fn(&mut [u8; 8]);

struct Net {
    now: Instant,
    rng: XorShift,
    /// Loss probability in 1/1000.
    loss: u64,
    stats: Stats,
    /// Optional in-flight mutation of server→client frames (index counted from 0).
    corrupt_s2c: Option<(usize, Mutator)>,
}

impl Net {
    fn new(seed: u64, loss: u64) -> Self {
        Net {
            now: Instant::ZERO,
            rng: XorShift(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1),
            loss,
            stats: Stats::default(),
            corrupt_s2c: None,
        }
    }

    /// Put `f` on the bus: time advances by its exact bit time at 1 Mbit/s; returns whether it arrives.
    fn send(&mut self, f: &CanFrame) -> bool {
        let bits = frame_bits(f, false);
        self.stats.bits_exact += u64::from(bits);
        self.stats.bits_worst += u64::from(frame_bits(f, true));
        self.now += Duration::from_micros(u64::from(bits));
        let lost = self.rng.next() % 1000 < self.loss;
        self.stats.lost += usize::from(lost);
        !lost
    }
}

const NODE: u8 = 5;

fn node() -> NodeId {
    NodeId::new(NODE).unwrap()
}

/// Drive both sides until the client reports a final event and the link is quiet, then let the server
/// run into its own timeout if it is still busy. Panics if nothing can make progress (a hang).
fn run(
    client: &mut SdoClient,
    server: &mut SdoServer,
    od: &mut TestOd,
    data: &[u8],
    rx: &mut [u8],
    net: &mut Net,
) -> (ClientEvent, Vec<ClientEvent>) {
    let mut fin = None;
    let mut all = Vec::new();
    for _ in 0..1_000_000 {
        let mut progressed = false;
        if let Some(f) = client.poll_transmit(data) {
            progressed = true;
            net.stats.c2s += 1;
            assert_eq!(f.dlc(), 8, "client frames are 8 bytes");
            if net.send(&f) {
                server.handle_frame(net.now, &f, od);
            }
        }
        if let Some(f) = server.poll_transmit(od) {
            progressed = true;
            let idx = net.stats.s2c;
            net.stats.s2c += 1;
            assert_eq!(f.dlc(), 8, "server frames are 8 bytes");
            let mut f = f;
            if let Some((k, m)) = net.corrupt_s2c
                && k == idx
            {
                let mut b = *f.data8();
                m(&mut b);
                f = CanFrame::new_standard(f.cob_id().unwrap(), &b).unwrap();
            }
            if net.send(&f) {
                client.handle_frame(net.now, &f, rx);
            }
        }
        while let Some(ev) = client.poll_event() {
            all.push(ev);
            if !matches!(
                ev,
                ClientEvent::Retrying { .. } | ClientEvent::FellBackToSegmented { .. }
            ) {
                assert!(fin.is_none(), "two final events: {fin:?}, {ev:?}");
                fin = Some(ev);
            }
        }
        let _ = server.poll_event();
        if progressed {
            continue;
        }
        if let Some(ev) = fin
            && !server.is_busy()
        {
            return (ev, all);
        }
        let next = [client.poll_timeout(), server.poll_timeout()]
            .into_iter()
            .flatten()
            .min();
        let Some(t) = next else {
            panic!(
                "hang: no frame, no timer, client final = {fin:?}, server busy = {}",
                server.is_busy()
            );
        };
        net.now = net.now.max(t);
        client.handle_timeout(net.now);
        server.handle_timeout(net.now, od);
    }
    panic!("transfer did not finish in 10^6 steps");
}

fn pattern(n: usize, seed: u8) -> Vec<u8> {
    (0..n)
        .map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed) ^ 0x5A)
        .collect()
}

const SIZES: [usize; 10] = [0, 1, 4, 5, 7, 8, 300, 889, 1024, 2000];

#[derive(Clone, Copy, Debug)]
enum Kind {
    UpSeg,
    UpBlock,
    DownSeg,
    DownBlock,
}
const KINDS: [Kind; 4] = [Kind::UpSeg, Kind::UpBlock, Kind::DownSeg, Kind::DownBlock];

struct Outcome {
    event: ClientEvent,
    events: Vec<ClientEvent>,
    stats: Stats,
    od: TestOd,
    rx: Vec<u8>,
    old: Vec<u8>,
    new: Vec<u8>,
}

fn transfer(kind: Kind, len: usize, seed: u64, loss: u64, ccfg: ClientConfig) -> Outcome {
    let new = pattern(len, seed as u8);
    let old = pattern(len + 3, 0x77);
    let mut od = TestOd::new(match kind {
        Kind::UpSeg | Kind::UpBlock => new.clone(),
        _ => old.clone(),
    });
    let mut server = SdoServer::new(node(), ServerConfig::default());
    let mut client = SdoClient::new(node(), ccfg);
    let mut net = Net::new(seed, loss);
    let mut rx = vec![0u8; MAX_DOMAIN];
    let mode = match kind {
        Kind::UpSeg | Kind::DownSeg => Mode::Segmented,
        _ => Mode::Block,
    };
    match kind {
        Kind::UpSeg | Kind::UpBlock => client.upload(net.now, DOMAIN, 0, mode).unwrap(),
        _ => client.download(net.now, DOMAIN, 0, &new, mode).unwrap(),
    }
    let (event, events) = run(&mut client, &mut server, &mut od, &new, &mut rx, &mut net);
    Outcome {
        event,
        events,
        stats: net.stats,
        od,
        rx,
        old,
        new,
    }
}

fn check_ok(kind: Kind, len: usize, o: &Outcome) {
    let want = &o.new;
    match (kind, o.event) {
        (
            Kind::UpSeg | Kind::UpBlock,
            ClientEvent::Uploaded {
                index: DOMAIN,
                sub: 0,
                len: n,
            },
        ) => {
            assert_eq!(n, len);
            assert_eq!(&o.rx[..n], &want[..], "{kind:?} {len}: uploaded bytes");
        }
        (
            Kind::DownSeg | Kind::DownBlock,
            ClientEvent::Downloaded {
                index: DOMAIN,
                sub: 0,
            },
        ) => {
            assert_eq!(&o.od.domain, want, "{kind:?} {len}: downloaded bytes");
        }
        (_, ev) => panic!("{kind:?} {len}: {ev:?}"),
    }
}

#[test]
fn every_kind_and_size_lossless() {
    for kind in KINDS {
        for len in SIZES {
            let o = transfer(kind, len, 0, 0, ClientConfig::default());
            check_ok(kind, len, &o);
            assert_eq!(o.stats.lost, 0);
            assert_eq!(o.events.len(), 1, "no retries on a clean link");
        }
    }
}

/// Expected frame counts, from the protocol definitions (not from the code under test).
fn expected_frames(kind: Kind, len: usize, blksize: usize) -> usize {
    let segs = if len == 0 { 1 } else { len.div_ceil(7) };
    match kind {
        // Expedited: request + response. Segmented: initiate pair + request/response per segment.
        Kind::UpSeg | Kind::DownSeg if (1..=4).contains(&len) => 2,
        Kind::UpSeg | Kind::DownSeg => 2 + 2 * segs,
        // Block upload: initiate, initiate response, start, segments, one ack per sub-block, end, end response.
        // Block download: initiate, response, segments, one ack per sub-block, end, end response.
        Kind::UpBlock => segs + 5 + segs.div_ceil(blksize),
        Kind::DownBlock => segs + 4 + segs.div_ceil(blksize),
    }
}

#[test]
fn frame_counts_are_minimal() {
    for blksize in [127u8, 16, 1] {
        let cfg = ClientConfig {
            blksize,
            ..ClientConfig::default()
        };
        for len in SIZES {
            for kind in KINDS {
                let o = transfer(kind, len, 0, 0, cfg);
                check_ok(kind, len, &o);
                // Block downloads use the server's block size (127), uploads the client's.
                let b = match kind {
                    Kind::DownBlock => 127,
                    _ => usize::from(blksize),
                };
                assert_eq!(
                    o.stats.c2s + o.stats.s2c,
                    expected_frames(kind, len, b),
                    "{kind:?} {len} blksize {blksize}"
                );
            }
        }
    }
}

/// Prints the frame / bus-time table for the report (run with `--nocapture`).
#[test]
fn bus_time_report() {
    println!("kind       bytes  frames  bus-time-exact(us)  bus-time-worst(us)  payload-kB/s");
    for kind in KINDS {
        for len in [0usize, 1, 4, 5, 7, 8, 300, 889, 1024] {
            let o = transfer(kind, len, 0, 0, ClientConfig::default());
            check_ok(kind, len, &o);
            let frames = o.stats.c2s + o.stats.s2c;
            println!(
                "{:<10} {:>5} {:>7} {:>19} {:>19} {:>13.1}",
                format!("{kind:?}"),
                len,
                frames,
                o.stats.bits_exact,
                o.stats.bits_worst,
                len as f64 / o.stats.bits_exact as f64 * 1e3
            );
        }
    }
}

#[test]
fn lossy_link_retries_or_aborts_never_corrupts() {
    let cfg = ClientConfig {
        retries: 4,
        ..ClientConfig::default()
    };
    let mut ok = 0;
    let mut failed = 0;
    for loss in [20u64, 100, 300] {
        for seed in 1..=40u64 {
            for kind in KINDS {
                for len in [0usize, 4, 5, 300, 1024] {
                    let o = transfer(kind, len, seed, loss, cfg);
                    match o.event {
                        ClientEvent::Failed { error, .. } => {
                            failed += 1;
                            // A lost frame shows as a timeout; a lost abort can make the server see a
                            // new initiate mid-transfer, which is still a clean failure.
                            assert!(
                                matches!(
                                    error,
                                    ClientError::LocalAbort(AbortCode::Timeout)
                                        | ClientError::ServerAbort(AbortCode::Timeout)
                                        | ClientError::LocalAbort(AbortCode::InvalidCommand)
                                        | ClientError::ServerAbort(AbortCode::InvalidCommand)
                                        | ClientError::ServerAbort(AbortCode::ToggleNotAlternated)
                                        | ClientError::LocalAbort(AbortCode::ToggleNotAlternated)
                                        | ClientError::ServerAbort(AbortCode::InvalidSequence)
                                ),
                                "{kind:?} {len} loss {loss} seed {seed}: {error:?}"
                            );
                            if matches!(kind, Kind::DownSeg | Kind::DownBlock) {
                                // All or nothing: the old value or the complete new one.
                                assert!(
                                    o.od.domain == o.old || o.od.domain == o.new,
                                    "half-applied download"
                                );
                            }
                        }
                        _ => {
                            ok += 1;
                            check_ok(kind, len, &o);
                        }
                    }
                }
            }
        }
    }
    println!("lossy: {ok} succeeded, {failed} failed cleanly");
    assert!(
        ok > failed,
        "with retries most transfers succeed: {ok} vs {failed}"
    );
}

fn f605(b: [u8; 8]) -> CanFrame {
    CanFrame::new_standard(0x605, &b).unwrap()
}

/// Replays the live python-canopen 2.4.1 block-upload trace (ecosystem-notes §5.2): 300-byte DOMAIN,
/// node 5, data byte i = 7·i + 3 (mod 256), CRC 0x9536 as computed by python's `binascii.crc_hqx`.
#[test]
fn python_canopen_block_upload_trace() {
    let data: Vec<u8> = (0..300u32).map(|i| (7 * i + 3) as u8).collect();
    let mut od = TestOd::new(data);
    let mut s = SdoServer::new(node(), ServerConfig::default());
    let t = Instant::ZERO;
    s.handle_frame(
        t,
        &f605([0xa4, 0x00, 0x20, 0x00, 0x7f, 0x00, 0x00, 0x00]),
        &mut od,
    );
    assert_eq!(
        s.poll_transmit(&mut od).unwrap().data8(),
        &[0xc6, 0x00, 0x20, 0x00, 0x2c, 0x01, 0x00, 0x00]
    );
    assert!(s.poll_transmit(&mut od).is_none());
    s.handle_frame(t, &f605([0xa3, 0, 0, 0, 0, 0, 0, 0]), &mut od);
    let mut segs = Vec::new();
    while let Some(f) = s.poll_transmit(&mut od) {
        assert_eq!(f.cob_id(), Some(0x585));
        segs.push(*f.data8());
    }
    assert_eq!(segs.len(), 43);
    assert_eq!(segs[0], [0x01, 0x03, 0x0a, 0x11, 0x18, 0x1f, 0x26, 0x2d]);
    assert_eq!(segs[42], [0xab, 0x0d, 0x14, 0x1b, 0x22, 0x29, 0x30, 0x00]);
    s.handle_frame(t, &f605([0xa2, 0x2b, 0x7f, 0, 0, 0, 0, 0]), &mut od);
    assert_eq!(
        s.poll_transmit(&mut od).unwrap().data8(),
        &[0xc5, 0x36, 0x95, 0, 0, 0, 0, 0]
    );
    s.handle_frame(t, &f605([0xa1, 0, 0, 0, 0, 0, 0, 0]), &mut od);
    assert!(s.poll_transmit(&mut od).is_none());
    assert!(!s.is_busy());
    assert_eq!(s.poll_timeout(), None);

    // Expedited 2-byte download from the same trace.
    s.handle_frame(
        t,
        &f605([0x2b, 0x01, 0x20, 0x00, 0x01, 0x02, 0x00, 0x00]),
        &mut od,
    );
    assert_eq!(
        s.poll_transmit(&mut od).unwrap().data8(),
        &[0x60, 0x01, 0x20, 0x00, 0, 0, 0, 0]
    );
    assert_eq!(od.u16val, 0x0201);
}

fn request(s: &mut SdoServer, od: &mut TestOd, b: [u8; 8]) -> [u8; 8] {
    s.handle_frame(Instant::ZERO, &f605(b), od);
    *s.poll_transmit(od).expect("an answer").data8()
}

fn abort_of(b: [u8; 8]) -> AbortCode {
    match SdoResponse::parse(&b) {
        Ok(SdoResponse::Abort { code, .. }) => code,
        other => panic!("expected abort, got {other:?}"),
    }
}

#[test]
fn server_abort_codes() {
    let mut od = TestOd::new(vec![1, 2, 3, 4, 5, 6, 7, 8]);
    let mut s = SdoServer::new(node(), ServerConfig::default());
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0x40, 0x00, 0x30, 0, 0, 0, 0, 0])),
        AbortCode::NoObject
    );
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0x40, 0x00, 0x10, 7, 0, 0, 0, 0])),
        AbortCode::NoSubIndex
    );
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0x40, 0x02, 0x20, 0, 0, 0, 0, 0])),
        AbortCode::WriteOnly
    );
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0x23, 0x00, 0x10, 0, 1, 2, 3, 4])),
        AbortCode::ReadOnly
    );
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0x2f, 0x01, 0x20, 0, 1, 0, 0, 0])),
        AbortCode::LengthMismatch
    );
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0xE0, 0x00, 0x20, 0, 0, 0, 0, 0])),
        AbortCode::InvalidCommand
    );
    // Segment request without a transfer.
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0x60, 0, 0, 0, 0, 0, 0, 0])),
        AbortCode::InvalidCommand
    );
    // Block upload with block size 0 and 128.
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0xa4, 0x00, 0x20, 0, 0, 0, 0, 0])),
        AbortCode::InvalidBlockSize
    );
    assert_eq!(
        abort_of(request(
            &mut s,
            &mut od,
            [0xa4, 0x00, 0x20, 0, 128, 0, 0, 0]
        )),
        AbortCode::InvalidBlockSize
    );
    // Too big for the dictionary.
    assert_eq!(
        abort_of(request(
            &mut s,
            &mut od,
            [0x21, 0x00, 0x20, 0, 0x00, 0x10, 0, 0]
        )),
        AbortCode::OutOfMemory
    );
    // Toggle error in a segmented upload.
    assert_eq!(
        request(&mut s, &mut od, [0x40, 0x00, 0x20, 0, 0, 0, 0, 0])[0],
        0x41
    );
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0x70, 0, 0, 0, 0, 0, 0, 0])),
        AbortCode::ToggleNotAlternated
    );
    // Segmented download longer than announced.
    assert_eq!(
        request(&mut s, &mut od, [0x21, 0x00, 0x20, 0, 3, 0, 0, 0])[0],
        0x60
    );
    assert_eq!(
        abort_of(request(&mut s, &mut od, [0x00, 1, 2, 3, 4, 5, 6, 7])),
        AbortCode::LengthTooHigh
    );
    assert_eq!(od.domain, vec![1, 2, 3, 4, 5, 6, 7, 8], "nothing applied");
    // pst: a block upload of 8 bytes with threshold 10 is answered as a normal (segmented) upload.
    assert_eq!(
        request(&mut s, &mut od, [0xa4, 0x00, 0x20, 0, 127, 10, 0, 0])[0],
        0x41
    );
    // Block download with a wrong CRC: nothing committed.
    assert_eq!(
        request(&mut s, &mut od, [0xc6, 0x00, 0x20, 0, 3, 0, 0, 0])[..5],
        [0xa4, 0x00, 0x20, 0, 127]
    );
    assert_eq!(
        request(&mut s, &mut od, [0x81, 9, 9, 9, 0, 0, 0, 0])[..3],
        [0xa2, 1, 127]
    );
    assert_eq!(
        abort_of(request(
            &mut s,
            &mut od,
            [0xc1 | (4 << 2), 0xde, 0xad, 0, 0, 0, 0, 0]
        )),
        AbortCode::CrcError
    );
    assert_eq!(
        od.domain,
        vec![1, 2, 3, 4, 5, 6, 7, 8],
        "nothing applied after CRC error"
    );
    // Validation by the dictionary at commit (first byte 0xEE is invalid): old value kept.
    let crc = protocol::crc16::checksum(&[0xEE, 1, 2]);
    assert_eq!(
        request(&mut s, &mut od, [0xc6, 0x00, 0x20, 0, 3, 0, 0, 0])[0],
        0xa4
    );
    assert_eq!(
        request(&mut s, &mut od, [0x81, 0xEE, 1, 2, 0, 0, 0, 0])[..3],
        [0xa2, 1, 127]
    );
    let [lo, hi] = crc.to_le_bytes();
    assert_eq!(
        abort_of(request(
            &mut s,
            &mut od,
            [0xc1 | (4 << 2), lo, hi, 0, 0, 0, 0, 0]
        )),
        AbortCode::InvalidValue
    );
    assert_eq!(od.domain, vec![1, 2, 3, 4, 5, 6, 7, 8]);
    assert!(!s.is_busy());
}

#[test]
fn server_protocol_timeout() {
    let mut od = TestOd::new(vec![0; 20]);
    let cfg = ServerConfig {
        timeout: Duration::from_millis(50),
        ..ServerConfig::default()
    };
    let mut s = SdoServer::new(node(), cfg);
    s.handle_frame(
        Instant::from_millis(10),
        &f605([0x21, 0x00, 0x20, 0, 20, 0, 0, 0]),
        &mut od,
    );
    assert_eq!(s.poll_transmit(&mut od).unwrap().data8()[0], 0x60);
    assert_eq!(s.poll_timeout(), Some(Instant::from_millis(60)));
    s.handle_timeout(Instant::from_millis(59), &mut od);
    assert!(
        s.poll_transmit(&mut od).is_none(),
        "early timeout is a no-op"
    );
    s.handle_timeout(Instant::from_millis(60), &mut od);
    let b = *s.poll_transmit(&mut od).unwrap().data8();
    assert_eq!(b, [0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x04, 0x05]);
    assert!(!od.staging, "staged data dropped");
    assert!(!s.is_busy());
}

#[test]
fn client_reports_server_abort_and_small_buffer() {
    let mut od = TestOd::new(vec![7; 100]);
    let mut s = SdoServer::new(node(), ServerConfig::default());
    let mut c = SdoClient::new(node(), ClientConfig::default());
    let mut net = Net::new(1, 0);
    c.upload(net.now, 0x3000, 0, Mode::Segmented).unwrap();
    let (ev, _) = run(&mut c, &mut s, &mut od, &[], &mut [0u8; 16], &mut net);
    assert_eq!(
        ev,
        ClientEvent::Failed {
            index: 0x3000,
            sub: 0,
            error: ClientError::ServerAbort(AbortCode::NoObject)
        }
    );
    for mode in [Mode::Segmented, Mode::Block] {
        c.upload(net.now, DOMAIN, 0, mode).unwrap();
        assert_eq!(
            c.upload(net.now, DOMAIN, 0, mode),
            Err(protocol::sdo::client::StartError::Busy)
        );
        let (ev, _) = run(&mut c, &mut s, &mut od, &[], &mut [0u8; 16], &mut net);
        assert_eq!(
            ev,
            ClientEvent::Failed {
                index: DOMAIN,
                sub: 0,
                error: ClientError::LocalAbort(AbortCode::OutOfMemory)
            }
        );
    }
}

#[test]
fn client_retries_then_times_out_without_server() {
    let cfg = ClientConfig {
        retries: 2,
        ..ClientConfig::default()
    };
    let mut c = SdoClient::new(node(), cfg);
    let mut now = Instant::ZERO;
    c.upload(now, DOMAIN, 0, Mode::Block).unwrap();
    let mut sent = Vec::new();
    let mut events = Vec::new();
    while c.is_busy() {
        while let Some(f) = c.poll_transmit(&[]) {
            sent.push(f.data8()[0]);
        }
        now = c.poll_timeout().unwrap();
        c.handle_timeout(now);
        events.extend(c.poll_event());
    }
    while let Some(f) = c.poll_transmit(&[]) {
        sent.push(f.data8()[0]);
    }
    // initiate, (abort, initiate) × 2, final abort
    assert_eq!(sent, [0xa4, 0x80, 0xa4, 0x80, 0xa4, 0x80]);
    assert_eq!(events.len(), 3);
    assert_eq!(
        events[2],
        ClientEvent::Failed {
            index: DOMAIN,
            sub: 0,
            error: ClientError::LocalAbort(AbortCode::Timeout)
        }
    );
    assert_eq!(now, Instant::from_millis(900));
}

/// A server that refuses block transfer (like python-canopen's own SdoServer): the client falls back.
#[test]
fn client_falls_back_to_segmented() {
    let mut c = SdoClient::new(node(), ClientConfig::default());
    let t = Instant::ZERO;
    let mut rx = [0u8; 8];
    c.upload(t, DOMAIN, 0, Mode::Block).unwrap();
    assert_eq!(c.poll_transmit(&[]).unwrap().data8()[0], 0xa4);
    let abort =
        CanFrame::new_standard(0x585, &[0x80, 0x00, 0x20, 0x00, 0x01, 0x00, 0x04, 0x05]).unwrap();
    c.handle_frame(t, &abort, &mut rx);
    assert_eq!(
        c.poll_event(),
        Some(ClientEvent::FellBackToSegmented {
            index: DOMAIN,
            sub: 0
        })
    );
    assert_eq!(
        c.poll_transmit(&[]).unwrap().data8(),
        &[0x40, 0x00, 0x20, 0x00, 0, 0, 0, 0]
    );
    let exp = CanFrame::new_standard(0x585, &[0x4b, 0x00, 0x20, 0x00, 0xAA, 0xBB, 0, 0]).unwrap();
    c.handle_frame(t, &exp, &mut rx);
    assert_eq!(
        c.poll_event(),
        Some(ClientEvent::Uploaded {
            index: DOMAIN,
            sub: 0,
            len: 2
        })
    );
    assert_eq!(rx[..2], [0xAA, 0xBB]);
}

/// A corrupted block segment on the way to the client shows up as a CRC error and the client retries.
#[test]
fn client_detects_crc_error_and_retries() {
    let mut od = TestOd::new(pattern(100, 0));
    let mut s = SdoServer::new(node(), ServerConfig::default());
    let mut c = SdoClient::new(node(), ClientConfig::default());
    let mut net = Net::new(3, 0);
    net.corrupt_s2c = Some((3, |b| b[4] ^= 0x10));
    let mut rx = vec![0u8; 200];
    c.upload(net.now, DOMAIN, 0, Mode::Block).unwrap();
    let (ev, all) = run(&mut c, &mut s, &mut od, &[], &mut rx, &mut net);
    assert!(
        all.iter().any(|e| matches!(
            e,
            ClientEvent::Retrying {
                reason: AbortCode::CrcError,
                ..
            }
        )),
        "{all:?}"
    );
    assert_eq!(
        ev,
        ClientEvent::Uploaded {
            index: DOMAIN,
            sub: 0,
            len: 100
        }
    );
    assert_eq!(&rx[..100], &pattern(100, 0)[..]);
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Random frames (biased towards SDO commands) never panic the server, and everything it sends is
        /// an 8-byte frame on 0x585 that parses as a response or a block segment.
        #[test]
        fn server_survives_random_frames(frames in proptest::collection::vec(
            (prop_oneof![Just(0x605u16), Just(0x605), Just(0x605), Just(0x585), 0u16..0x800],
             proptest::collection::vec(any::<u8>(), 0..=8),
             prop_oneof![Just(0xa4u8), Just(0xa3), Just(0xa2), Just(0xa1), Just(0xc6), Just(0x21), Just(0x40), any::<u8>()],
             0u64..2000),
            0..60)) {
            let mut od = TestOd::new(pattern(50, 1));
            let mut s = SdoServer::new(node(), ServerConfig::default());
            let mut now = Instant::ZERO;
            for (id, mut data, cmd, dt) in frames {
                if let Some(b) = data.first_mut() { *b = cmd; }
                now += Duration::from_micros(dt * 100);
                let f = CanFrame::new_standard(id, &data).unwrap();
                s.handle_frame(now, &f, &mut od);
                s.handle_timeout(now, &mut od);
                let mut n = 0;
                while let Some(out) = s.poll_transmit(&mut od) {
                    n += 1;
                    prop_assert!(n <= 128, "bounded output per input");
                    prop_assert_eq!(out.cob_id(), Some(0x585));
                    prop_assert_eq!(out.dlc(), 8);
                    prop_assert!(SdoResponse::parse(out.payload()).is_ok() || BlockSegment::parse(out.payload()).is_ok());
                }
                if let Some(t) = s.poll_timeout() { prop_assert!(t > now); }
            }
        }
    }
}
