//! candump log format (can-utils `candump -l` / `log2asc` / python-can `CanutilsLogReader`).
//!
//! One frame per line: `(SECONDS.MICROS) CHANNEL ID#DATA`, e.g. `(0.001234) can0 605#4000200000000000`.
//! `ID` is 3 uppercase hex digits for a standard identifier, 8 for an extended one; `DATA` is
//! contiguous uppercase hex; a remote frame is `ID#R` (with the DLC digit, `ID#R8`, when non-zero).
//! Timestamps are virtual time since the start of the simulation, 6 fractional digits.

use std::io::{self, Write};

use embedded_can::{ExtendedId, Frame, Id, StandardId};
use protocol::time::Instant;
use protocol::wire::CanFrame;

/// One parsed log line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogEntry {
    /// Timestamp, µs.
    pub time: Instant,
    /// Interface name (`can0`).
    pub channel: String,
    /// The frame.
    pub frame: CanFrame,
}

/// Why a log line could not be parsed (1-based line number and byte column in that line).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("candump log line {line}, column {column}: {what}")]
pub struct ParseError {
    /// 1-based line number (1 for [`parse_line`]).
    pub line: usize,
    /// 1-based byte column where the problem starts.
    pub column: usize,
    /// What is wrong.
    pub what: String,
}

/// Formats one line (without newline) into `out`.
pub fn format_line(out: &mut String, time: Instant, channel: &str, frame: &CanFrame) {
    use std::fmt::Write as _;
    let us = time.as_micros();
    // Writing to a String cannot fail.
    let _ = write!(
        out,
        "({}.{:06}) {} ",
        us / 1_000_000,
        us % 1_000_000,
        channel
    );
    if frame.is_extended() {
        let _ = write!(out, "{:08X}#", frame.raw_id());
    } else {
        let _ = write!(out, "{:03X}#", frame.raw_id());
    }
    if frame.is_remote_frame() {
        out.push('R');
        if frame.dlc() > 0 {
            let _ = write!(out, "{}", frame.dlc());
        }
    } else {
        for b in frame.payload() {
            let _ = write!(out, "{b:02X}");
        }
    }
}

/// Writes candump log lines to any `io::Write` (buffer it: one `write` per line otherwise).
pub struct CandumpWriter<W: Write> {
    out: W,
    channel: String,
    line: String,
}

impl<W: Write> CandumpWriter<W> {
    /// A writer labelling every frame with `channel` (e.g. `can0`).
    pub fn new(out: W, channel: impl Into<String>) -> Self {
        CandumpWriter {
            out,
            channel: channel.into(),
            line: String::with_capacity(64),
        }
    }

    /// Appends one frame.
    pub fn write(&mut self, time: Instant, frame: &CanFrame) -> io::Result<()> {
        self.line.clear();
        format_line(&mut self.line, time, &self.channel, frame);
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    /// Flushes the underlying writer.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// The underlying writer.
    pub fn into_inner(self) -> W {
        self.out
    }
}

fn err(column: usize, what: impl Into<String>) -> ParseError {
    ParseError {
        line: 1,
        column,
        what: what.into(),
    }
}

fn hex_val(c: u8) -> Option<u8> {
    (c as char).to_digit(16).map(|d| d as u8)
}

/// Parses one line (surrounding whitespace ignored).
pub fn parse_line(line: &str) -> Result<LogEntry, ParseError> {
    let lead = line.len() - line.trim_start().len();
    let s = line.trim();
    let col = |off: usize| lead + off + 1;
    let rest = s
        .strip_prefix('(')
        .ok_or_else(|| err(col(0), "expected '(' before the timestamp"))?;
    let close = rest
        .find(')')
        .ok_or_else(|| err(col(1), "missing ')' after the timestamp"))?;
    let ts = &rest[..close];
    let (secs, frac) = ts
        .split_once('.')
        .ok_or_else(|| err(col(1), format!("timestamp '{ts}' is not SECONDS.MICROS")))?;
    let secs: u64 = secs
        .parse()
        .map_err(|_| err(col(1), format!("bad seconds '{secs}'")))?;
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|c| c.is_ascii_digit()) {
        return Err(err(
            col(2 + secs.to_string().len()),
            format!("bad fraction '{frac}'"),
        ));
    }
    // Scale the fraction to µs (truncating digits beyond 6).
    let mut micros: u64 = 0;
    for (i, c) in frac
        .bytes()
        .chain(std::iter::repeat(b'0'))
        .take(6)
        .enumerate()
    {
        let _ = i;
        micros = micros * 10 + u64::from(c - b'0');
    }
    let time = secs
        .checked_mul(1_000_000)
        .and_then(|s| s.checked_add(micros))
        .map(Instant::from_micros)
        .ok_or_else(|| err(col(1), "timestamp overflows"))?;

    let after = &rest[close + 1..];
    let after_off = 1 + close + 1;
    let t1 = after.trim_start();
    let chan_off = after_off + (after.len() - t1.len());
    let (channel, frame_txt) = t1.split_once(char::is_whitespace).ok_or_else(|| {
        err(
            col(chan_off),
            "expected 'CHANNEL ID#DATA' after the timestamp",
        )
    })?;
    let frame_txt = frame_txt.trim();
    let frame_off = s.len() - frame_txt.len();
    let (id_txt, data_txt) = frame_txt
        .split_once('#')
        .ok_or_else(|| err(col(frame_off), format!("'{frame_txt}' has no '#'")))?;
    if id_txt.is_empty() || !id_txt.bytes().all(|c| c.is_ascii_hexdigit()) {
        return Err(err(col(frame_off), format!("bad identifier '{id_txt}'")));
    }
    let raw = u32::from_str_radix(id_txt, 16)
        .map_err(|_| err(col(frame_off), format!("bad identifier '{id_txt}'")))?;
    let id: Id = match id_txt.len() {
        3 => StandardId::new(raw as u16)
            .filter(|_| raw <= 0x7FF)
            .map(Id::Standard)
            .ok_or_else(|| err(col(frame_off), format!("standard id {raw:#X} > 0x7FF")))?,
        8 => ExtendedId::new(raw)
            .map(Id::Extended)
            .ok_or_else(|| err(col(frame_off), format!("extended id {raw:#X} > 0x1FFFFFFF")))?,
        n => {
            return Err(err(
                col(frame_off),
                format!("identifier '{id_txt}' has {n} digits (3 = standard, 8 = extended)"),
            ));
        }
    };
    let data_off = frame_off + id_txt.len() + 1;
    let frame = if let Some(dlc) = data_txt.strip_prefix('R') {
        let dlc = if dlc.is_empty() {
            0
        } else {
            dlc.parse::<usize>()
                .ok()
                .filter(|d| *d <= 8)
                .ok_or_else(|| err(col(data_off + 1), format!("bad remote DLC '{dlc}'")))?
        };
        CanFrame::new_remote(id, dlc).ok_or_else(|| err(col(data_off), "bad remote frame"))?
    } else {
        let b = data_txt.as_bytes();
        if b.len() % 2 != 0 || b.len() > 16 {
            return Err(err(
                col(data_off),
                format!("data '{data_txt}' is not 0..=8 bytes of contiguous hex"),
            ));
        }
        let mut buf = [0u8; 8];
        for (i, pair) in b.chunks(2).enumerate() {
            let (Some(h), Some(l)) = (hex_val(pair[0]), hex_val(pair[1])) else {
                return Err(err(
                    col(data_off + 2 * i),
                    format!("'{}' is not a hex byte", &data_txt[2 * i..2 * i + 2]),
                ));
            };
            buf[i] = h << 4 | l;
        }
        CanFrame::new(id, &buf[..b.len() / 2]).ok_or_else(|| err(col(data_off), "bad frame"))?
    };
    Ok(LogEntry {
        time,
        channel: channel.to_string(),
        frame,
    })
}

/// Parses a whole log; blank lines are skipped. Errors carry the 1-based line number.
pub fn parse_log(text: &str) -> Result<Vec<LogEntry>, ParseError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let e = parse_line(line).map_err(|mut e| {
            e.line = i + 1;
            e
        })?;
        out.push(e);
    }
    Ok(out)
}
