//! socketcand's text framing: the `< … >` elements both ends of a socketcand TCP connection
//! exchange (the simulator's server `sim::socketcand`, the host's client
//! `modrob_canopen::bus::socketcand`).
//!
//! [`Scanner`] cuts a byte stream into elements with a fixed buffer: no allocation, O(n) in the
//! input, memory bounded by [`MAX_ELEMENT`] whatever arrives.
//!
//! * Bytes outside an element (before a `<`) are discarded at once and counted.
//! * A `<` inside an element starts a new element; the unterminated one is discarded.
//! * An element longer than [`MAX_ELEMENT`] bytes (brackets included) is refused: reported once
//!   as [`Piece::TooLong`] when its length passes the limit, and the rest of it, up to its `>`
//!   (or the next `<`), discarded.

/// Longest element accepted, bytes from `<` to `>` inclusive. The longest element of the raw
/// protocol is a frame, `< frame 1FFFFFFF 18446744073709551615.999999 0011223344556677 >` (66
/// bytes) from the server and `< send 1FFFFFFF 8 00 11 22 33 44 55 66 77 >` (44 bytes) from a
/// client; handshake and error messages are shorter than 64. Twice the longest leaves room for
/// padding and other servers' spacing.
pub const MAX_ELEMENT: usize = 128;

/// What [`Scanner::feed`] found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Piece<'a> {
    /// A complete element: the bytes between `<` and `>` (exclusive).
    Element(&'a [u8]),
    /// An element passed [`MAX_ELEMENT`] bytes without its `>`; it is being discarded.
    TooLong,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    /// Between elements: discarding until `<`.
    Outside,
    /// After `<`: collecting.
    Inside,
    /// In an over-long element: discarding until `>` or `<`.
    Skipping,
}

/// Cuts a byte stream into `< … >` elements (see the module documentation).
#[derive(Clone, Debug)]
pub struct Scanner {
    buf: [u8; MAX_ELEMENT - 2],
    len: usize,
    state: State,
    discarded: u64,
    too_long: u64,
}

impl Default for Scanner {
    fn default() -> Self {
        Self::new()
    }
}

impl Scanner {
    /// A scanner between elements.
    pub const fn new() -> Self {
        Scanner {
            buf: [0; MAX_ELEMENT - 2],
            len: 0,
            state: State::Outside,
            discarded: 0,
            too_long: 0,
        }
    }

    /// Bytes discarded so far: outside elements, in unterminated and in over-long elements.
    pub fn discarded(&self) -> u64 {
        self.discarded
    }

    /// Over-long elements refused so far.
    pub fn too_long(&self) -> u64 {
        self.too_long
    }

    /// Is the scanner inside an element (a partial element is buffered or being skipped)?
    pub fn in_element(&self) -> bool {
        self.state != State::Outside
    }

    /// Scans `bytes`, calling `on` for every complete element and every refusal, in order.
    pub fn feed(&mut self, mut bytes: &[u8], mut on: impl FnMut(Piece<'_>)) {
        while !bytes.is_empty() {
            match self.state {
                State::Outside => match bytes.iter().position(|&c| c == b'<') {
                    Some(i) => {
                        self.discarded += i as u64;
                        self.state = State::Inside;
                        self.len = 0;
                        bytes = &bytes[i + 1..];
                    }
                    None => {
                        self.discarded += bytes.len() as u64;
                        return;
                    }
                },
                State::Inside => {
                    let end = bytes.iter().position(|&c| c == b'>' || c == b'<');
                    let body = &bytes[..end.unwrap_or(bytes.len())];
                    let room = self.buf.len() - self.len;
                    if body.len() > room {
                        // `<` + buffered + this body passes the limit before any `>`.
                        self.discarded += (self.len + 1) as u64;
                        self.too_long += 1;
                        self.state = State::Skipping;
                        on(Piece::TooLong);
                        continue;
                    }
                    self.buf[self.len..self.len + body.len()].copy_from_slice(body);
                    self.len += body.len();
                    match end {
                        None => return,
                        Some(i) if bytes[i] == b'>' => {
                            self.state = State::Outside;
                            bytes = &bytes[i + 1..];
                            on(Piece::Element(&self.buf[..self.len]));
                        }
                        Some(i) => {
                            // A new `<`: the unterminated element is dropped.
                            self.discarded += (self.len + 1) as u64;
                            self.len = 0;
                            bytes = &bytes[i + 1..];
                        }
                    }
                }
                State::Skipping => match bytes.iter().position(|&c| c == b'>' || c == b'<') {
                    Some(i) => {
                        self.discarded += i as u64 + u64::from(bytes[i] == b'>');
                        self.state = if bytes[i] == b'<' {
                            self.len = 0;
                            State::Inside
                        } else {
                            State::Outside
                        };
                        bytes = &bytes[i + 1..];
                    }
                    None => {
                        self.discarded += bytes.len() as u64;
                        return;
                    }
                },
            }
        }
    }
}

/// Splits an element's inside into ASCII-whitespace separated words (no allocation).
pub fn words(inner: &[u8]) -> impl Iterator<Item = &[u8]> {
    inner
        .split(|c| c.is_ascii_whitespace())
        .filter(|w| !w.is_empty())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::string::String;
    use std::vec::Vec;

    fn scan(chunks: &[&[u8]]) -> (Vec<String>, Scanner) {
        let mut s = Scanner::new();
        let mut out = Vec::new();
        for c in chunks {
            s.feed(c, |p| {
                out.push(match p {
                    Piece::Element(e) => String::from_utf8_lossy(e).into_owned(),
                    Piece::TooLong => String::from("TOO LONG"),
                })
            });
        }
        (out, s)
    }

    #[test]
    fn elements_across_chunks_and_garbage_between() {
        let (out, s) = scan(&[b"xx< hi >yy< o", b"k >", b"<", b" frame 1 2 >"]);
        assert_eq!(out, [" hi ", " ok ", " frame 1 2 "]);
        assert_eq!(s.discarded(), 4);
        assert!(!s.in_element());
    }

    #[test]
    fn a_new_bracket_restarts_the_element() {
        let (out, s) = scan(&[b"< send 1 <", b" echo >"]);
        assert_eq!(out, [" echo "]);
        assert_eq!(s.discarded(), 9, "the first `<` and its 8 bytes");
    }

    #[test]
    fn over_long_elements_are_refused_once_and_skipped() {
        let mut long = Vec::from(&b"<"[..]);
        long.extend(core::iter::repeat_n(b'x', 300));
        long.extend_from_slice(b">< echo >");
        // Exactly the limit passes, one more byte is refused.
        let mut max = Vec::from(&b"<"[..]);
        max.extend(core::iter::repeat_n(b'y', MAX_ELEMENT - 2));
        max.push(b'>');
        let mut over = Vec::from(&b"<"[..]);
        over.extend(core::iter::repeat_n(b'z', MAX_ELEMENT - 1));
        over.push(b'>');
        let (out, s) = scan(&[&long[..100], &long[100..], &max, &over]);
        assert_eq!(out.len(), 4, "{out:?}");
        assert_eq!(out[0], "TOO LONG");
        assert_eq!(out[1], " echo ");
        assert_eq!(out[2].len(), MAX_ELEMENT - 2);
        assert_eq!(out[3], "TOO LONG");
        assert_eq!(s.too_long(), 2);
        assert_eq!(s.discarded(), 302 + MAX_ELEMENT as u64 + 1);
    }

    #[test]
    fn words_split_on_any_whitespace() {
        let w: Vec<&[u8]> = words(b"  send\t123 \r\n8 ").collect();
        assert_eq!(w, [&b"send"[..], b"123", b"8"]);
    }
}
