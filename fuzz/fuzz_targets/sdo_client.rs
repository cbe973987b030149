//! The SDO client (`protocol::sdo::client`) against hostile and lossy servers: uploads and
//! downloads, expedited / segmented / block.
//!
//! Input: `[mode, len_lo, len_hi, cfg, rest…]`.
//! * `mode` bit 0: upload (1) or download (0); bit 1: block (1) or segmented/expedited (0);
//!   bit 2: **lossy** (1) or **hostile** (0).
//! * `len`: object size (0..=1200): the server's DOMAIN for uploads, the data for downloads.
//! * `cfg`: bits 0–6 block size (clamped by the client), bit 7 CRC; retries = `len_hi >> 6`.
//!
//! **Hostile**: `rest` is repeated `[ctl, dt, bytes…]` — `ctl % 9` payload bytes on 0x585 (or,
//! with bit 6, on another node's 0x580 + n), after `dt` ms. Asserts: no panic; every frame the
//! client sends is 8 bytes on 0x605; an upload never reports more bytes than the buffer; once
//! the frames stop, the transfer ends (done or failed, with its event) after at most
//! `retries + 1` timeouts, i.e. within `(retries + 1) × timeout` of virtual time.
//!
//! **Lossy**: the real SDO server (`protocol::sdo::server`) with a known object; every frame in
//! either direction consumes one byte of `rest`: `b & 7 == 0` drops it, `b >> 4` ms of delay
//! before delivery. Asserts additionally (segmented transfers, and block transfers with CRC): a
//! reported upload is exactly the server's object, a reported download is exactly what the
//! server's object holds afterwards; once `rest` is used
//! up (a perfect channel) the transfer ends within `(retries + 1) × timeout` and a bounded
//! number of frames.
#![no_main]

use std::collections::VecDeque;

use libfuzzer_sys::fuzz_target;
use protocol::cob::NodeId;
use protocol::od::ObjectDictionary;
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, ClientEvent, Mode, SdoClient};
use protocol::sdo::server::{SdoServer, ServerConfig};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

const CAP: usize = 1200;
const TIMEOUT: Duration = Duration::from_millis(50);

/// A staged DOMAIN at 0x2000 (committed on the last chunk) and a read-only U32 at 0x1000.
struct Od {
    domain: [u8; CAP],
    len: usize,
    stage: [u8; CAP],
    staged: usize,
}

impl ObjectDictionary for Od {
    fn size(&self, index: u16, sub: u8) -> Result<usize, AbortCode> {
        match (index, sub) {
            (0x1000, 0) => Ok(4),
            (0x2000, 0) => Ok(self.len),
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
        let src: &[u8] = match (index, sub) {
            (0x1000, 0) => &[0x92, 0x01, 0x02, 0x00],
            (0x2000, 0) => &self.domain[..self.len],
            _ => return Err(AbortCode::NoObject),
        };
        let n = src.len().saturating_sub(offset).min(buf.len());
        buf[..n].copy_from_slice(&src[offset..offset + n]);
        Ok(n)
    }
    fn begin_write(&mut self, index: u16, _sub: u8, size: Option<usize>) -> Result<(), AbortCode> {
        self.staged = 0;
        match index {
            0x2000 if size.is_some_and(|s| s > CAP) => Err(AbortCode::OutOfMemory),
            0x2000 => Ok(()),
            0x1000 => Err(AbortCode::ReadOnly),
            _ => Err(AbortCode::NoObject),
        }
    }
    fn write(
        &mut self,
        index: u16,
        _sub: u8,
        offset: usize,
        data: &[u8],
        last: bool,
    ) -> Result<(), AbortCode> {
        if index != 0x2000 {
            return Err(AbortCode::NoObject);
        }
        if offset != self.staged {
            return Err(AbortCode::General);
        }
        let end = offset + data.len();
        if end > CAP {
            return Err(AbortCode::OutOfMemory);
        }
        self.stage[offset..end].copy_from_slice(data);
        self.staged = end;
        if last {
            self.domain[..end].copy_from_slice(&self.stage[..end]);
            self.len = end;
        }
        Ok(())
    }
}

/// Pseudo-random object contents (not all equal, so a shifted or repeated segment shows).
fn pattern(len: usize, seed: u8) -> Vec<u8> {
    let mut x = u32::from(seed) | 0x100;
    (0..len)
        .map(|_| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            (x >> 16) as u8
        })
        .collect()
}

/// `SDO_FUZZ_TRACE=1` prints every step of the lossy mode (for reading a crash).
fn trace() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("SDO_FUZZ_TRACE").is_some())
}

fn is_terminal(ev: &ClientEvent) -> bool {
    matches!(
        ev,
        ClientEvent::Uploaded { .. } | ClientEvent::Downloaded { .. } | ClientEvent::Failed { .. }
    )
}

fn check_out(f: &CanFrame) {
    assert_eq!(f.cob_id(), Some(0x605), "client sent on the wrong COB-ID");
    assert_eq!(f.payload().len(), 8, "client sent a short SDO frame");
}

fuzz_target!(|data: &[u8]| {
    let [mode, len_lo, len_hi, cfg_b, rest @ ..] = data else {
        return;
    };
    let upload = mode & 1 != 0;
    let xfer = if mode & 2 != 0 {
        Mode::Block
    } else {
        Mode::Segmented
    };
    let lossy = mode & 4 != 0;
    let len = usize::from(u16::from_le_bytes([*len_lo, *len_hi & 0x3F])) % (CAP + 1);
    let cfg = ClientConfig {
        timeout: TIMEOUT,
        retries: len_hi >> 6,
        blksize: cfg_b & 0x7F,
        crc: cfg_b & 0x80 != 0,
    };
    let node = NodeId::new(5).unwrap();
    let mut client = SdoClient::new(node, cfg);
    let object = pattern(len, *len_lo ^ *mode);
    let mut now = Instant::ZERO;
    if upload {
        client.upload(now, 0x2000, 0, xfer).unwrap();
    } else {
        client.download(now, 0x2000, 0, &object, xfer).unwrap();
    }
    if lossy {
        run_lossy(client, cfg, upload, xfer == Mode::Block, &object, rest);
    } else {
        run_hostile(&mut client, cfg, upload, &object, rest, &mut now);
    }
});

/// Drains the client's output; returns the terminal event if the transfer ended.
fn drain(
    client: &mut SdoClient,
    tx_data: &[u8],
    out: &mut impl FnMut(CanFrame),
) -> Option<ClientEvent> {
    let mut n = 0;
    while let Some(f) = client.poll_transmit(tx_data) {
        check_out(&f);
        n += 1;
        assert!(n <= 256, "poll_transmit never runs dry");
        out(f);
    }
    let ev = client.poll_event()?;
    if is_terminal(&ev) {
        assert!(!client.is_busy(), "terminal event {ev:?} but still busy");
        Some(ev)
    } else {
        None
    }
}

fn run_hostile(
    client: &mut SdoClient,
    cfg: ClientConfig,
    upload: bool,
    object: &[u8],
    mut rest: &[u8],
    now: &mut Instant,
) {
    let mut rx_buf = [0u8; CAP];
    let tx: &[u8] = if upload { &[] } else { object };
    let check_ev = |ev: &ClientEvent| {
        if let ClientEvent::Uploaded { len, .. } = ev {
            assert!(
                *len <= CAP,
                "upload of {len} bytes into a {CAP}-byte buffer"
            );
            assert!(upload, "upload reported for a download");
        }
        if let ClientEvent::Downloaded { .. } = ev {
            assert!(!upload, "download reported for an upload");
        }
    };
    if let Some(ev) = drain(client, tx, &mut |_| {}) {
        check_ev(&ev);
        return;
    }
    while let [ctl, dt, tail @ ..] = rest {
        let n = usize::from(*ctl % 9).min(tail.len());
        let (bytes, next) = tail.split_at(n);
        rest = next;
        *now += Duration::from_millis(u64::from(*dt));
        let id = if ctl & 0x40 != 0 {
            0x580 + u16::from(ctl & 0x3F)
        } else {
            0x585
        };
        if let Some(f) = CanFrame::new_standard(id, bytes) {
            client.handle_frame(*now, &f, &mut rx_buf);
        }
        client.handle_timeout(*now);
        if let Some(ev) = drain(client, tx, &mut |_| {}) {
            check_ev(&ev);
            return;
        }
        if !client.is_busy() {
            return;
        }
    }
    // Silence: only time passes.
    let silent_from = *now;
    let limit = silent_from + TIMEOUT * (u32::from(cfg.retries) + 1);
    for _ in 0..=u32::from(cfg.retries) {
        let Some(d) = client.poll_timeout() else {
            panic!("busy transfer without a deadline");
        };
        assert!(d <= limit, "deadline {d:?} beyond {limit:?} in silence");
        *now = d.max(*now);
        client.handle_timeout(*now);
        if let Some(ev) = drain(client, tx, &mut |_| {}) {
            check_ev(&ev);
            return;
        }
    }
    panic!(
        "transfer still running {:?} after the frames stopped ({} retries)",
        *now - silent_from,
        cfg.retries
    );
}

/// Consumes one channel byte: `None` = drop, `Some(delay)` = deliver after the delay.
fn channel(rest: &mut &[u8]) -> Option<Duration> {
    match rest.split_first() {
        None => Some(Duration::ZERO),
        Some((b, tail)) => {
            *rest = tail;
            if b & 7 == 0 {
                None
            } else {
                Some(Duration::from_millis(u64::from(b >> 4)))
            }
        }
    }
}

fn run_lossy(
    mut client: SdoClient,
    cfg: ClientConfig,
    upload: bool,
    block: bool,
    object: &[u8],
    rest: &[u8],
) {
    let mut od = Od {
        domain: [0; CAP],
        len: 0,
        stage: [0; CAP],
        staged: 0,
    };
    if upload {
        od.domain[..object.len()].copy_from_slice(object);
        od.len = object.len();
    } else {
        // Something else, so a download that did not happen shows.
        od.domain[..3].copy_from_slice(&[0xEE; 3]);
        od.len = 3;
    }
    let mut server = SdoServer::new(
        NodeId::new(5).unwrap(),
        ServerConfig {
            timeout: Duration::from_millis(200),
            blksize: 127,
        },
    );
    let tx: &[u8] = if upload { &[] } else { object };
    let mut rx_buf = [0u8; CAP];
    let mut now = Instant::ZERO;
    let mut rest = rest;
    // In flight: (due, frame).
    let mut to_server: VecDeque<(Instant, CanFrame)> = VecDeque::new();
    let mut to_client: VecDeque<(Instant, CanFrame)> = VecDeque::new();
    let mut perfect_from: Option<(Instant, u32)> = None;
    let frames_bound =
        4 * (3 + object.len().div_ceil(7) as u32) * (u32::from(cfg.retries) + 1) + 16;
    let mut steps = 0u32;
    let mut event = None;
    loop {
        steps += 1;
        assert!(steps < 1_000_000, "lossy transfer does not end");
        if trace() {
            let fr = |q: &VecDeque<(Instant, CanFrame)>| {
                q.iter()
                    .map(|(t, f)| format!("@{} {:02x?}", t.as_micros(), f.payload()))
                    .collect::<Vec<_>>()
            };
            eprintln!(
                "t={} to_server={:?} to_client={:?}",
                now.as_micros(),
                fr(&to_server),
                fr(&to_client)
            );
        }
        // Client output into the channel.
        let mut out = Vec::new();
        if let Some(ev) = drain(&mut client, tx, &mut |f| out.push(f)) {
            event = Some(ev);
        }
        for f in out {
            if let Some(d) = channel(&mut rest) {
                to_server.push_back((now + d, f));
            }
        }
        if let Some(ev) = event {
            // Block transfers without CRC cannot tell a late duplicate of the initiate answer
            // (0xC6 / 0xC2) from the genuine "last" segment 70 / 66 when the object has exactly
            // that many segments (seed crash-dfdb5c18…): CiA 301 leaves such a desync to the
            // CRC. Data are checked for segmented transfers and block transfers with CRC.
            if !(block && !cfg.crc) {
                check_lossy(&ev, upload, object, &od, &rx_buf);
            }
            return;
        }
        if rest.is_empty() && perfect_from.is_none() {
            perfect_from = Some((now, steps));
        }
        if let Some((t0, s0)) = perfect_from {
            let limit = t0 + TIMEOUT * (u32::from(cfg.retries) + 1) + Duration::from_millis(16);
            assert!(
                now <= limit,
                "perfect channel: still running {:?} after the losses ended",
                now - t0
            );
            assert!(
                steps - s0 <= frames_bound,
                "perfect channel: {} steps after the losses ended (bound {frames_bound})",
                steps - s0
            );
        }
        // Deliver what is due, in order per direction.
        let mut moved = false;
        while to_server.front().is_some_and(|(t, _)| *t <= now) {
            let (_, f) = to_server.pop_front().unwrap();
            server.handle_frame(now, &f, &mut od);
            moved = true;
        }
        server.handle_timeout(now, &mut od);
        let mut n = 0;
        while let Some(f) = server.poll_transmit(&mut od) {
            n += 1;
            assert!(n <= 256);
            if let Some(d) = channel(&mut rest) {
                to_client.push_back((now + d, f));
            }
        }
        let _ = server.poll_event();
        while to_client.front().is_some_and(|(t, _)| *t <= now) {
            let (_, f) = to_client.pop_front().unwrap();
            client.handle_frame(now, &f, &mut rx_buf);
            moved = true;
        }
        client.handle_timeout(now);
        if moved || n > 0 {
            continue;
        }
        // Nothing to do now: jump to the next due frame or deadline.
        let next = [
            to_server.front().map(|(t, _)| *t),
            to_client.front().map(|(t, _)| *t),
            client.poll_timeout(),
            server.poll_timeout(),
        ]
        .into_iter()
        .flatten()
        .min();
        match next {
            Some(t) if t > now => now = t,
            Some(_) => {}
            None => {
                if client.is_busy() {
                    panic!("busy client without a deadline and nothing in flight");
                }
            }
        }
    }
}

fn check_lossy(ev: &ClientEvent, upload: bool, object: &[u8], od: &Od, rx_buf: &[u8]) {
    match *ev {
        ClientEvent::Uploaded { len, .. } => {
            assert!(upload);
            assert_eq!(
                &rx_buf[..len],
                object,
                "upload reported success with other data than the server's object"
            );
        }
        ClientEvent::Downloaded { .. } => {
            assert!(!upload);
            assert_eq!(
                &od.domain[..od.len],
                object,
                "download reported success but the server holds other data"
            );
        }
        _ => {}
    }
}
