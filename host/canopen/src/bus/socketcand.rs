//! socketcand TCP client (raw mode): `modrob sim --socketcand`, or a socketcand daemon on a
//! machine with a real bus.
//!
//! Handshake: server `< hi >`; `< open CHANNEL >` → `< ok >`; `< rawmode >` → `< ok >`. Then
//! `< send ID DLC B0 … >` out and `< frame ID SEC.USEC DATA >` in (contiguous hex data).
//! Server timestamps are ignored: [`CanBus::now`] is this host's monotonic clock.
//!
//! **Own-frame echo** (modrob's extension, see `sim::socketcand`): after raw mode the client
//! asks `< ownframes >`; `modrob sim --socketcand` answers `< ok >` and sends each of our frames
//! back as `< sent ID SEC.USEC DATA >` once it is on the simulated bus, which
//! [`CanBus::recv_timed`] reports as an echo ([`CanBus::echoes`] is then `true`). A real
//! socketcand answers `< error unknown command >` (its `< echo >` is only a keep-alive): the
//! connection goes on without echoes, as before.
//!
//! Input is cut with [`protocol::socketcand::Scanner`] (a fixed buffer): bytes outside `< … >`
//! are discarded as they arrive, an element longer than [`MAX_ELEMENT`] bytes is refused
//! (logged) and skipped, so whatever a server sends costs O(n) once and no memory.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::os::fd::AsRawFd;
use std::time::Duration;

use embedded_can::{ExtendedId, Frame, Id, StandardId};
use protocol::socketcand::{MAX_ELEMENT, Piece, Scanner};
use protocol::time::Instant;
use protocol::wire::CanFrame;

use super::{BusError, CanBus, WallClock};

/// Time allowed for connecting and for each handshake reply.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(3);
/// Longest wait for the answer to `< ownframes >` while connecting.
const OWN_FRAMES_WAIT: Duration = Duration::from_millis(200);
/// Longest wait for room in the TCP send buffer.
const WRITE_TIMEOUT: Duration = Duration::from_millis(100);

/// A connection to a socketcand server in raw mode.
pub struct SocketcandBus {
    stream: TcpStream,
    what: String,
    clock: WallClock,
    scanner: Scanner,
    /// Handshake replies (normalized `< … >`) until raw mode is on.
    replies: Option<VecDeque<String>>,
    /// Received frames not yet returned (with the time their bytes were read, and whether each
    /// is an echo of ours): at most one read's worth ([`READ_CHUNK`] / 14 bytes, the shortest
    /// frame element) — `recv` reads only when this is empty.
    frames: VecDeque<super::Received>,
    /// The server echoes our frames (`< ownframes >` was answered `< ok >`).
    own_frames: bool,
    /// `< ownframes >` was sent and not answered yet.
    own_frames_asked: bool,
    line: String,
    /// Elements that were not frames (or too long), logged individually up to [`LOGGED`].
    ignored: u64,
}

/// Bytes read per `read` call.
const READ_CHUNK: usize = 2048;
/// Ignored elements logged one by one; after that only every 1000th.
const LOGGED: u64 = 20;

impl SocketcandBus {
    /// Connects to `host:port` and opens `channel` in raw mode.
    pub fn connect(host: &str, port: u16, channel: &str) -> Result<Self, BusError> {
        let what = format!("socketcand {host}:{port}/{channel}");
        let io = |op: &str, e: std::io::Error| BusError::Io {
            what: format!("{what}: {op}"),
            cause: e,
        };
        let addrs: Vec<_> = (host, port)
            .to_socket_addrs()
            .map_err(|e| io("resolve", e))?
            .collect();
        let mut last = None;
        let mut stream = None;
        for a in addrs {
            match TcpStream::connect_timeout(&a, HANDSHAKE_TIMEOUT) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last = Some(e),
            }
        }
        let stream = stream.ok_or_else(|| {
            io(
                "connect",
                last.unwrap_or_else(|| std::io::Error::new(ErrorKind::NotFound, "no address")),
            )
        })?;
        stream.set_nodelay(true).map_err(|e| io("set_nodelay", e))?;
        stream
            .set_nonblocking(true)
            .map_err(|e| io("set_nonblocking", e))?;
        let mut bus = SocketcandBus {
            stream,
            what,
            clock: WallClock::start(),
            scanner: Scanner::new(),
            replies: Some(VecDeque::new()),
            frames: VecDeque::with_capacity(READ_CHUNK / 14 + 1),
            own_frames: false,
            own_frames_asked: false,
            line: String::with_capacity(64),
            ignored: 0,
        };
        bus.expect("< hi >", "greeting")?;
        bus.write_cmd(&format!("< open {channel} >"))?;
        bus.expect("< ok >", "reply to open")?;
        bus.write_cmd("< rawmode >")?;
        bus.expect("< ok >", "reply to rawmode")?;
        // Raw mode: what came with the last reply are frames.
        let at = bus.clock.now();
        for msg in bus.replies.take().unwrap_or_default() {
            match parse_frame_msg(&msg) {
                Some(frame) => bus.frames.push_back(super::Received {
                    frame,
                    at,
                    echo: false,
                }),
                None => bus.ignore(msg.as_bytes()),
            }
        }
        bus.ask_own_frames()?;
        tracing::info!(bus = %bus.what, echo = bus.own_frames, "bus connected (raw mode)");
        Ok(bus)
    }

    /// Asks for the echo of our frames (`< ownframes >`) and waits up to [`OWN_FRAMES_WAIT`]
    /// (or until a read's worth of frames arrived meanwhile, which are kept) for the answer. A
    /// server without the extension refuses (`< error … >`) or says nothing: no echoes; an
    /// `< ok >` that comes later still turns them on (the server echoes only frames sent after
    /// it set the mode, and answers before echoing any).
    fn ask_own_frames(&mut self) -> Result<(), BusError> {
        self.own_frames_asked = true;
        self.write_cmd("< ownframes >")?;
        let deadline = self.clock.now() + OWN_FRAMES_WAIT;
        while self.own_frames_asked && self.frames.len() < READ_CHUNK / 14 {
            if !self.fill(deadline)? && self.clock.until(deadline).is_zero() {
                break;
            }
        }
        Ok(())
    }

    /// Writes `cmd` whole. The stream is non-blocking: a full send buffer is waited out for at
    /// most [`WRITE_TIMEOUT`], then [`BusError::TxFull`].
    fn write_cmd(&mut self, cmd: &str) -> Result<(), BusError> {
        let mut rest = cmd.as_bytes();
        let io = |what: &str, e| BusError::Io {
            what: format!("{what}: write"),
            cause: e,
        };
        while !rest.is_empty() {
            match self.stream.write(rest) {
                Ok(0) => return Err(BusError::Closed(self.what.clone())),
                Ok(n) => rest = &rest[n..],
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    match super::wait_writable(self.stream.as_raw_fd(), WRITE_TIMEOUT) {
                        Ok(true) => {}
                        Ok(false) => return Err(BusError::TxFull),
                        Err(e) => return Err(io(&self.what, e)),
                    }
                }
                Err(e) => return Err(io(&self.what, e)),
            }
        }
        Ok(())
    }

    /// Reads one `< … >` message (handshake phase) and checks it is exactly `want`.
    fn expect(&mut self, want: &str, during: &str) -> Result<(), BusError> {
        let deadline = self.clock.now() + HANDSHAKE_TIMEOUT;
        loop {
            if let Some(msg) = self.take_message() {
                return if msg == want {
                    Ok(())
                } else {
                    Err(BusError::Protocol {
                        what: self.what.clone(),
                        detail: format!(
                            "{during}: expected '{want}', got '{}'",
                            protocol::record::printable(&msg)
                        ),
                    })
                };
            }
            if !self.fill(deadline)? {
                return Err(BusError::Protocol {
                    what: self.what.clone(),
                    detail: format!("{during}: no '{want}' within {HANDSHAKE_TIMEOUT:?}"),
                });
            }
        }
    }

    /// The next handshake reply (normalized spacing).
    fn take_message(&mut self) -> Option<String> {
        self.replies.as_mut()?.pop_front()
    }

    /// Logs an element that is not a frame (the first [`LOGGED`], then every 1000th).
    fn ignore(&mut self, inner: &[u8]) {
        self.ignored += 1;
        if self.ignored <= LOGGED || self.ignored.is_multiple_of(1000) {
            log::warn!(
                "{}: ignoring '<{}>' ({} ignored so far)",
                self.what,
                protocol::record::printable(&String::from_utf8_lossy(inner)),
                self.ignored
            );
        }
    }

    /// Reads what arrives before `deadline`; `Ok(false)` when nothing did.
    fn fill(&mut self, deadline: Instant) -> Result<bool, BusError> {
        // Past the deadline a zero-length wait still reads what has arrived.
        let left = self.clock.until(deadline);
        // The stream is non-blocking; wait with a µs-precise timeout (see `wait_readable`).
        match super::wait_readable(self.stream.as_raw_fd(), left) {
            Ok(true) => {}
            Ok(false) => return Ok(false),
            Err(e) => {
                return Err(BusError::Io {
                    what: format!("{}: poll", self.what),
                    cause: e,
                });
            }
        }
        let mut chunk = [0u8; READ_CHUNK];
        match self.stream.read(&mut chunk) {
            Ok(0) => Err(BusError::Closed(self.what.clone())),
            Ok(n) => {
                self.scan(&chunk[..n]);
                Ok(true)
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(false),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(true),
            Err(e) => Err(BusError::Io {
                what: format!("{}: read", self.what),
                cause: e,
            }),
        }
    }

    /// Cuts `bytes` into elements: handshake replies while connecting, frames (into the frame
    /// queue, without allocating) in raw mode.
    fn scan(&mut self, bytes: &[u8]) {
        let mut scanner = std::mem::take(&mut self.scanner);
        scanner.feed(bytes, |p| match p {
            Piece::Element(inner) => {
                if let Some(replies) = self.replies.as_mut() {
                    let words: Vec<String> = protocol::socketcand::words(inner)
                        .map(|w| String::from_utf8_lossy(w).into_owned())
                        .collect();
                    replies.push_back(format!("< {} >", words.join(" ")));
                    return;
                }
                let text = core::str::from_utf8(inner).ok();
                if self.own_frames_asked {
                    match text.and_then(|t| t.split_whitespace().next()) {
                        Some("ok") => {
                            self.own_frames = true;
                            self.own_frames_asked = false;
                            return;
                        }
                        Some("error") => {
                            self.own_frames_asked = false;
                            return;
                        }
                        _ => {}
                    }
                }
                let echo = self.own_frames
                    && text.and_then(|t| t.split_whitespace().next()) == Some("sent");
                let keyword = if echo { "sent" } else { "frame" };
                let parsed = text.and_then(|t| parse_keyword_words(t, keyword));
                match parsed {
                    Some(frame) => self.frames.push_back(super::Received {
                        frame,
                        at: self.clock.now(),
                        echo,
                    }),
                    None => self.ignore(inner),
                }
            }
            Piece::TooLong => {
                self.ignore(format!("element longer than {MAX_ELEMENT} bytes").as_bytes())
            }
        });
        self.scanner = scanner;
    }
}

/// `< send ID DLC B0 … >` for `frame` into `out` (cleared first; no allocation once `out` has
/// 44 bytes of capacity).
pub fn format_send(frame: &CanFrame, out: &mut String) {
    use std::fmt::Write as _;
    out.clear();
    if frame.is_extended() {
        let _ = write!(out, "< send {:08X} {}", frame.raw_id(), frame.dlc());
    } else {
        let _ = write!(out, "< send {:03X} {}", frame.raw_id(), frame.dlc());
    }
    for b in frame.payload() {
        let _ = write!(out, " {b:02X}");
    }
    out.push_str(" >");
}

/// Parses `< frame ID SEC.USEC DATA >` (any spacing); `None` for anything else.
pub fn parse_frame_msg(msg: &str) -> Option<CanFrame> {
    parse_frame_words(msg.trim().strip_prefix('<')?.strip_suffix('>')?)
}

/// Parses the inside of a `< frame ID SEC.USEC DATA >` message (`DATA` absent for an empty
/// frame).
fn parse_frame_words(inner: &str) -> Option<CanFrame> {
    parse_keyword_words(inner, "frame")
}

/// As [`parse_frame_words`], for `< KEYWORD ID SEC.USEC DATA >` (`sent`: an own-frame echo).
fn parse_keyword_words(inner: &str, keyword: &str) -> Option<CanFrame> {
    let mut parts = inner.split_whitespace();
    if parts.next()? != keyword {
        return None;
    }
    let id_txt = parts.next()?;
    let _ts = parts.next()?;
    let data_txt = parts.next().unwrap_or("");
    if parts.next().is_some() || !data_txt.len().is_multiple_of(2) || data_txt.len() > 16 {
        return None;
    }
    let raw = u32::from_str_radix(id_txt, 16).ok()?;
    let id: Id = if id_txt.len() <= 3 {
        Id::Standard(StandardId::new(u16::try_from(raw).ok()?)?)
    } else {
        Id::Extended(ExtendedId::new(raw)?)
    };
    let mut data = [0u8; 8];
    let n = data_txt.len() / 2;
    for (i, d) in data.iter_mut().enumerate().take(n) {
        *d = u8::from_str_radix(data_txt.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    CanFrame::new(id, &data[..n])
}

impl CanBus for SocketcandBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        format_send(frame, &mut self.line);
        let line = std::mem::take(&mut self.line);
        let r = self.write_cmd(&line);
        self.line = line;
        r
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        loop {
            match self.recv_timed(deadline)? {
                Some(r) if r.echo => {}
                r => return Ok(r.map(|r| r.frame)),
            }
        }
    }

    fn echoes(&self) -> bool {
        self.own_frames
    }

    fn wall_clock(&self) -> bool {
        true
    }

    fn recv_timed(&mut self, deadline: Instant) -> Result<Option<super::Received>, BusError> {
        loop {
            if let Some(f) = self.frames.pop_front() {
                return Ok(Some(f));
            }
            if !self.fill(deadline)? {
                return Ok(self.frames.pop_front());
            }
        }
    }

    fn now(&self) -> Instant {
        self.clock.now()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_server_frames() {
        let f = parse_frame_msg("< frame 585 1797122422.190356 4300100092010200 >").unwrap();
        assert_eq!(f.cob_id(), Some(0x585));
        assert_eq!(
            f.payload(),
            &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]
        );
        // Empty data: two spaces before '>' on the wire.
        let f = parse_frame_msg("< frame 000 0.000000 >").unwrap();
        assert_eq!(f.payload(), &[] as &[u8]);
        let f = parse_frame_msg("< frame 1ABCDEF0 1.5 AB >").unwrap();
        assert!(f.is_extended() && f.raw_id() == 0x1ABC_DEF0);
        assert!(parse_frame_msg("< frame 800 0.0 >").is_none());
        assert!(parse_frame_msg("< frame 123 0.0 ABC >").is_none());
        assert!(parse_frame_msg("< error 1 >").is_none());
    }

    #[test]
    fn connecting_to_a_closed_port_names_the_endpoint() {
        // Bind then drop to get a port that is (very likely) closed.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let e = SocketcandBus::connect("127.0.0.1", port, "can0")
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.starts_with(&format!("socketcand 127.0.0.1:{port}/can0: connect")),
            "{e}"
        );
    }
}
