//! Bounded input: every file the host reads is read through [`read_limited`], and every number of
//! seconds from a user through [`duration_from_secs`].
//!
//! Limits (a file longer than its limit is refused, naming the file and the limit, after reading at
//! most limit + 1 bytes — `/dev/zero` or a 2 GB file are refused at once):
//! * encoded module records: [`protocol::record::MAX_ENCODED_LEN`] bytes ([`MAX_RECORD_FILE_BYTES`]);
//! * characterization files (TOML): [`MAX_CHARACTERIZATION_BYTES`] = 4 MiB;
//! * JSON inputs (states, trajectories): [`MAX_JSON_BYTES`] = 16 MiB.

use std::fmt;
use std::io::Read;
use std::path::Path;
use std::time::Duration;

/// Longest encoded record file, bytes: the record's maximum encoded size.
pub const MAX_RECORD_FILE_BYTES: u64 = protocol::record::MAX_ENCODED_LEN as u64;
/// Longest characterization file, bytes (4 MiB; the bundled LWA-4P file is about 7 KiB).
pub const MAX_CHARACTERIZATION_BYTES: u64 = 4 << 20;
/// Longest JSON input file (`--states`, trajectories), bytes (16 MiB).
pub const MAX_JSON_BYTES: u64 = 16 << 20;
/// Longest duration accepted from a user, s (one day).
pub const MAX_DURATION_S: f64 = 86_400.0;

/// Why a bounded read failed.
#[derive(Debug)]
pub enum ReadError {
    /// The file could not be opened or read.
    Io { path: String, cause: std::io::Error },
    /// The file is longer than `limit` bytes.
    TooLong {
        path: String,
        what: &'static str,
        limit: u64,
    },
    /// The file is not UTF-8 text ([`read_text_limited`]); `offset` is the first invalid byte.
    NotUtf8 { path: String, offset: usize },
}

impl fmt::Display for ReadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReadError::Io { path, cause } => write!(f, "{path}: cannot read: {cause}"),
            ReadError::TooLong { path, what, limit } => write!(
                f,
                "{path}: longer than {limit} bytes, the limit for {what}; refused"
            ),
            ReadError::NotUtf8 { path, offset } => {
                write!(f, "{path}: not UTF-8 text: invalid byte at offset {offset}")
            }
        }
    }
}

impl std::error::Error for ReadError {}

/// The contents of `path`, at most `limit` bytes; a longer file (or an endless one such as
/// `/dev/zero`) is refused after reading `limit + 1` bytes. `what` names the kind of file in the error.
pub fn read_limited(path: &Path, limit: u64, what: &'static str) -> Result<Vec<u8>, ReadError> {
    let io = |cause| ReadError::Io {
        path: path.display().to_string(),
        cause,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut buf = Vec::new();
    file.take(limit.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(io)?;
    if buf.len() as u64 > limit {
        return Err(ReadError::TooLong {
            path: path.display().to_string(),
            what,
            limit,
        });
    }
    Ok(buf)
}

/// [`read_limited`] as UTF-8 text; invalid UTF-8 is an error naming the byte offset.
pub fn read_text_limited(path: &Path, limit: u64, what: &'static str) -> Result<String, ReadError> {
    let bytes = read_limited(path, limit, what)?;
    String::from_utf8(bytes).map_err(|e| ReadError::NotUtf8 {
        path: path.display().to_string(),
        offset: e.utf8_error().valid_up_to(),
    })
}

/// Seconds → [`Duration`], refusing what `Duration::from_secs_f64` would panic on or silently
/// accept: NaN, infinities, negative values and more than `max_s` seconds.
pub fn duration_from_secs(s: f64, max_s: f64) -> Result<Duration, DurationError> {
    if !s.is_finite() || s < 0.0 || s > max_s {
        return Err(DurationError::OutOfRange { secs: s, max_s });
    }
    Duration::try_from_secs_f64(s).map_err(|source| DurationError::NotADuration { secs: s, source })
}

/// Why [`duration_from_secs`] refused a number of seconds.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DurationError {
    /// NaN, infinite, negative, or more than the caller's bound.
    #[error("{secs} s is out of range 0 <= S <= {max_s} s")]
    OutOfRange {
        /// The seconds given.
        secs: f64,
        /// The caller's bound, s.
        max_s: f64,
    },
    /// In range but not representable as a [`Duration`].
    #[error("{secs} s: {source}")]
    NotADuration {
        /// The seconds given.
        secs: f64,
        /// What `Duration::try_from_secs_f64` said.
        source: std::time::TryFromFloatSecsError,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_are_checked() {
        assert_eq!(
            duration_from_secs(1.5, 10.0),
            Ok(Duration::from_millis(1500))
        );
        for bad in [f64::NAN, f64::INFINITY, -1.0, 1e300, 11.0] {
            assert!(duration_from_secs(bad, 10.0).is_err(), "{bad}");
        }
    }
}
