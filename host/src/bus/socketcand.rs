//! socketcand TCP client (raw mode): `modrob sim --socketcand`, or a socketcand daemon on a
//! machine with a real bus.
//!
//! Handshake: server `< hi >`; `< open CHANNEL >` → `< ok >`; `< rawmode >` → `< ok >`. Then
//! `< send ID DLC B0 … >` out and `< frame ID SEC.USEC DATA >` in (contiguous hex data).
//! Server timestamps are ignored: [`CanBus::now`] is this host's monotonic clock.

use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::os::fd::AsRawFd;
use std::time::Duration;

use embedded_can::{ExtendedId, Frame, Id, StandardId};
use protocol::time::Instant;
use protocol::wire::CanFrame;

use super::{BusError, CanBus, WallClock};

/// Time allowed for connecting and for each handshake reply.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(3);
/// Longest wait for room in the TCP send buffer.
const WRITE_TIMEOUT: Duration = Duration::from_millis(100);

/// A connection to a socketcand server in raw mode.
pub struct SocketcandBus {
    stream: TcpStream,
    what: String,
    clock: WallClock,
    buf: Vec<u8>,
    frames: VecDeque<CanFrame>,
    line: String,
}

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
            buf: Vec::with_capacity(4096),
            frames: VecDeque::with_capacity(256),
            line: String::with_capacity(64),
        };
        bus.expect("< hi >", "greeting")?;
        bus.write_cmd(&format!("< open {channel} >"))?;
        bus.expect("< ok >", "reply to open")?;
        bus.write_cmd("< rawmode >")?;
        bus.expect("< ok >", "reply to rawmode")?;
        Ok(bus)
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

    /// Removes the next complete `< … >` message from the buffer (normalized spacing).
    fn take_message(&mut self) -> Option<String> {
        let start = self.buf.iter().position(|&c| c == b'<')?;
        let len = self.buf[start..].iter().position(|&c| c == b'>')?;
        let inner = String::from_utf8_lossy(&self.buf[start + 1..start + len]).into_owned();
        self.buf.drain(..start + len + 1);
        let words: Vec<&str> = inner.split_whitespace().collect();
        Some(format!("< {} >", words.join(" ")))
    }

    /// Reads what arrives before `deadline`; `Ok(false)` when nothing did.
    fn fill(&mut self, deadline: Instant) -> Result<bool, BusError> {
        let left = self.clock.until(deadline);
        if left.is_zero() {
            return Ok(false);
        }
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
        let mut chunk = [0u8; 2048];
        match self.stream.read(&mut chunk) {
            Ok(0) => Err(BusError::Closed(self.what.clone())),
            Ok(n) => {
                self.buf.extend_from_slice(&chunk[..n]);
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

    /// Moves every complete `< frame … >` message of the buffer into the frame queue, without
    /// allocating (the bus cycle calls this every period).
    fn parse_pending(&mut self) {
        let mut used = 0;
        while let Some(start) = self.buf[used..].iter().position(|&c| c == b'<') {
            let from = used + start;
            let Some(len) = self.buf[from..].iter().position(|&c| c == b'>') else {
                break;
            };
            let inner = &self.buf[from + 1..from + len];
            match core::str::from_utf8(inner).ok().and_then(parse_frame_words) {
                Some(f) => self.frames.push_back(f),
                None => log::warn!(
                    "{}: ignoring '<{}>'",
                    self.what,
                    protocol::record::printable(&String::from_utf8_lossy(inner))
                ),
            }
            used = from + len + 1;
        }
        self.buf.drain(..used);
    }
}

/// Parses `< frame ID SEC.USEC DATA >` (any spacing); `None` for anything else.
pub fn parse_frame_msg(msg: &str) -> Option<CanFrame> {
    parse_frame_words(msg.trim().strip_prefix('<')?.strip_suffix('>')?)
}

/// Parses the inside of a `< frame ID SEC.USEC DATA >` message (`DATA` absent for an empty
/// frame).
fn parse_frame_words(inner: &str) -> Option<CanFrame> {
    let mut parts = inner.split_whitespace();
    if parts.next()? != "frame" {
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
        use std::fmt::Write as _;
        self.line.clear();
        if frame.is_extended() {
            let _ = write!(self.line, "< send {:08X} {}", frame.raw_id(), frame.dlc());
        } else {
            let _ = write!(self.line, "< send {:03X} {}", frame.raw_id(), frame.dlc());
        }
        for b in frame.payload() {
            let _ = write!(self.line, " {b:02X}");
        }
        self.line.push_str(" >");
        let line = std::mem::take(&mut self.line);
        let r = self.write_cmd(&line);
        self.line = line;
        r
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        loop {
            self.parse_pending();
            if let Some(f) = self.frames.pop_front() {
                return Ok(Some(f));
            }
            if !self.fill(deadline)? {
                self.parse_pending();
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
