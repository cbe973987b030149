//! Versioned, CRC-protected byte encoding of a [`ModuleRecord`] — what a module stores in flash and
//! serves at object 0x2000.
//!
//! Layout (all of it covered by the CRC):
//!
//! ```text
//! [version: u8 = RECORD_VERSION][postcard payload][CRC-32/ISO-HDLC of version+payload, little endian]
//! ```
//!
//! Decoding reads the version byte first (it defines the rest of the layout), then checks the CRC,
//! then requires postcard to consume the payload exactly. A record of another version is refused with
//! "unsupported record version N", never misread.

use core::fmt;

use crc::{CRC_32_ISO_HDLC, Crc};
use postcard::experimental::max_size::MaxSize;

use super::{ModuleRecord, RECORD_VERSION};

/// The CRC used to protect an encoded record (CRC-32/ISO-HDLC, as in Ethernet and zlib).
pub const RECORD_CRC: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Bytes of the version header.
pub const HEADER_LEN: usize = 1;
/// Bytes of the CRC trailer.
pub const CRC_LEN: usize = 4;
/// Largest postcard payload of any [`ModuleRecord`] (varints at their widest, a 16-byte name).
pub const MAX_PAYLOAD_LEN: usize = ModuleRecord::POSTCARD_MAX_SIZE;
/// Largest encoded record, bytes: version + payload + CRC. A buffer this long always suffices.
pub const MAX_ENCODED_LEN: usize = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN;
/// Shortest byte string that could be a record (version, one payload byte, CRC).
pub const MIN_ENCODED_LEN: usize = HEADER_LEN + 1 + CRC_LEN;

/// Why a record could not be encoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EncodeError {
    /// The output buffer cannot hold the record. `MAX_ENCODED_LEN` always suffices.
    BufferTooSmall { available: usize },
    /// postcard refused the record (does not happen for a well-formed `ModuleRecord`).
    Serialize(postcard::Error),
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EncodeError::BufferTooSmall { available } => write!(
                f,
                "output buffer of {available} bytes is too small for the record \
                 (a buffer of {MAX_ENCODED_LEN} bytes always suffices)"
            ),
            EncodeError::Serialize(e) => write!(f, "cannot serialize the record: {e}"),
        }
    }
}

/// Why bytes are not a valid encoded record. Offsets count from the first byte (the version byte).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// Fewer bytes than the shortest possible record.
    TooShort { len: usize },
    /// More bytes than the longest possible record.
    TooLong { len: usize },
    /// The version byte names a format this build cannot read. `crc_ok` tells whether the CRC
    /// nevertheless matches under this version's layout (if not, the bytes may simply be corrupted).
    UnsupportedVersion { version: u8, crc_ok: bool },
    /// The CRC stored in the last four bytes does not match the content.
    CrcMismatch {
        stored: u32,
        computed: u32,
        offset: usize,
    },
    /// The payload is not a valid record; `offset` is where the decoder stopped.
    Malformed {
        offset: usize,
        error: postcard::Error,
    },
    /// The record ends before the payload does: `count` unread bytes from `offset` on.
    TrailingBytes { offset: usize, count: usize },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            DecodeError::TooShort { len } => write!(
                f,
                "record too short: {len} bytes, a record has at least {MIN_ENCODED_LEN}"
            ),
            DecodeError::TooLong { len } => write!(
                f,
                "record too long: {len} bytes, a record has at most {MAX_ENCODED_LEN}"
            ),
            DecodeError::UnsupportedVersion { version, crc_ok } => {
                write!(
                    f,
                    "unsupported record version {version} at byte 0 (this build reads version {RECORD_VERSION})"
                )?;
                if !crc_ok {
                    write!(
                        f,
                        "; the CRC does not match either, the record may be corrupted"
                    )?;
                }
                Ok(())
            }
            DecodeError::CrcMismatch {
                stored,
                computed,
                offset,
            } => write!(
                f,
                "record CRC mismatch: stored 0x{stored:08x} at byte {offset}, computed 0x{computed:08x} \
                 (corrupted or truncated record)"
            ),
            DecodeError::Malformed { offset, ref error } => {
                write!(f, "malformed record payload at byte {offset}: {error}")
            }
            DecodeError::TrailingBytes { offset, count } => write!(
                f,
                "malformed record: {count} unused payload bytes from byte {offset} on"
            ),
        }
    }
}

impl core::error::Error for EncodeError {}
impl core::error::Error for DecodeError {}

/// Encode `rec` into `out`; returns the number of bytes written.
///
/// Does not validate the record (see [`super::validate`]); the caller decides whether an invalid
/// record may be stored.
pub fn encode(rec: &ModuleRecord, out: &mut [u8]) -> Result<usize, EncodeError> {
    let available = out.len();
    if available < MIN_ENCODED_LEN {
        return Err(EncodeError::BufferTooSmall { available });
    }
    out[0] = RECORD_VERSION;
    let payload_area = &mut out[HEADER_LEN..available - CRC_LEN];
    let payload_len = match postcard::to_slice(rec, payload_area) {
        Ok(p) => p.len(),
        Err(postcard::Error::SerializeBufferFull) => {
            return Err(EncodeError::BufferTooSmall { available });
        }
        Err(e) => return Err(EncodeError::Serialize(e)),
    };
    let body_len = HEADER_LEN + payload_len;
    let crc = RECORD_CRC.checksum(&out[..body_len]);
    out[body_len..body_len + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    Ok(body_len + CRC_LEN)
}

/// Decode an encoded record, checking length, version, CRC and that the payload is consumed exactly.
pub fn decode(bytes: &[u8]) -> Result<ModuleRecord, DecodeError> {
    let len = bytes.len();
    if len < MIN_ENCODED_LEN {
        return Err(DecodeError::TooShort { len });
    }
    if len > MAX_ENCODED_LEN {
        return Err(DecodeError::TooLong { len });
    }
    let body_len = len - CRC_LEN;
    let (body, trailer) = bytes.split_at(body_len);
    let mut crc_bytes = [0u8; CRC_LEN];
    crc_bytes.copy_from_slice(trailer);
    let stored = u32::from_le_bytes(crc_bytes);
    let computed = RECORD_CRC.checksum(body);
    let version = body[0];
    if version != RECORD_VERSION {
        return Err(DecodeError::UnsupportedVersion {
            version,
            crc_ok: stored == computed,
        });
    }
    if stored != computed {
        return Err(DecodeError::CrcMismatch {
            stored,
            computed,
            offset: body_len,
        });
    }
    let payload = &body[HEADER_LEN..];
    let mut de = postcard::Deserializer::from_bytes(payload);
    let result = serde::Deserialize::deserialize(&mut de);
    // The slice flavour's `finalize` only reports the unread rest; it cannot fail.
    let rest_len = de.finalize().map(|r| r.len()).unwrap_or(0);
    let offset = HEADER_LEN + payload.len() - rest_len;
    match result {
        Err(error) => Err(DecodeError::Malformed { offset, error }),
        Ok(_) if rest_len != 0 => Err(DecodeError::TrailingBytes {
            offset,
            count: rest_len,
        }),
        Ok(rec) => Ok(rec),
    }
}
