//! CDR encoding of ROS 2 messages: XCDR1 little-endian behind the 4-byte encapsulation header.

use byteorder::LittleEndian;
use serde::{Serialize, de::DeserializeOwned};

/// RTPS encapsulation identifier `CDR_LE` (plain CDR, little-endian), then two option bytes.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why bytes are not a message of the expected type.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Fewer than the 4 header bytes.
    #[error("{type_name}: {len} byte(s), shorter than the 4-byte encapsulation header")]
    Short { type_name: &'static str, len: usize },
    /// A representation other than `CDR_LE`.
    #[error(
        "{type_name}: encapsulation header {header:02x?} at byte 0 is not CDR_LE (00 01 00 00)"
    )]
    Header {
        type_name: &'static str,
        header: [u8; 2],
    },
    /// The body does not decode.
    #[error("{type_name}: CDR body (from byte 4): {reason}")]
    Body {
        type_name: &'static str,
        reason: String,
    },
    /// The encoder failed (a string with a NUL, …).
    #[error("{type_name}: encoding: {reason}")]
    Encode {
        type_name: &'static str,
        reason: String,
    },
}

/// `msg` as a serialized ROS 2 message: [`CDR_LE_HEADER`] then the XCDR1 little-endian body
/// (the bytes of an RTPS DATA submessage's payload and of an MCAP `cdr` message).
pub fn encode<T: Serialize + crate::RosMessage>(msg: &T) -> Result<Vec<u8>, CdrError> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&CDR_LE_HEADER);
    cdr_encoding::to_writer::<T, LittleEndian, _>(&mut out, msg).map_err(|e| CdrError::Encode {
        type_name: T::ROS_NAME,
        reason: e.to_string(),
    })?;
    Ok(out)
}

/// The message in `bytes` (header + body, as [`encode`] writes them). Trailing padding after
/// the body is accepted, as RTPS allows.
pub fn decode<T: DeserializeOwned + crate::RosMessage>(bytes: &[u8]) -> Result<T, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::Short {
            type_name: T::ROS_NAME,
            len: bytes.len(),
        });
    }
    if bytes[0..2] != CDR_LE_HEADER[0..2] {
        return Err(CdrError::Header {
            type_name: T::ROS_NAME,
            header: [bytes[0], bytes[1]],
        });
    }
    cdr_encoding::from_bytes::<T, LittleEndian>(&bytes[4..])
        .map(|(v, _)| v)
        .map_err(|e| CdrError::Body {
            type_name: T::ROS_NAME,
            reason: e.to_string(),
        })
}
