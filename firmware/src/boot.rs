//! Boot-time record handling: load the stored record, decode and validate it, and commit a new
//! one only after it decoded and validated.
//!
//! A module whose record is missing or bad still boots (it must answer SDO and report the problem
//! through EMCY and an error object, issue 5); [`RecordStatus`] says what is wrong, and only a
//! valid joint record yields [`DriveLimits`], so such a module never enables torque.

use embedded_storage::nor_flash::NorFlash;
use protocol::record::{self, DecodeError, ModuleRecord, ValidationError};

use crate::drive::DriveLimits;
use crate::storage::{RecordStore, StorageError};

/// What the module found in its record storage at boot.
#[derive(Clone, Debug, PartialEq)]
pub enum RecordStatus {
    /// Decoded and validated.
    Valid(ModuleRecord),
    /// Nothing was ever stored (both slots blank).
    Missing,
    /// Storage holds no readable record (both slots corrupt, flash error, record too long).
    Unreadable(StorageError),
    /// The stored bytes are not an encoded record (version, CRC, layout).
    Undecodable(DecodeError),
    /// The record decodes but a field is out of range (names module serial and field).
    Invalid(ValidationError),
}

impl RecordStatus {
    /// The record, if valid.
    pub fn record(&self) -> Option<&ModuleRecord> {
        match self {
            RecordStatus::Valid(r) => Some(r),
            _ => None,
        }
    }

    /// Torque limits for the drive: `Some` only for a valid joint record with usable limits.
    pub fn drive_limits(&self) -> Option<DriveLimits> {
        let j = self.record()?.joint()?;
        DriveLimits::from_joint(&j.joint).ok()
    }
}

/// Reads, decodes and validates the stored record. `buf` receives the encoded bytes (give it at
/// least [`record::MAX_ENCODED_LEN`] bytes; it stays valid for serving 0x2000 by SDO upload).
/// Returns the status and the encoded length (0 unless the bytes were read).
pub fn load_record<F: NorFlash>(
    store: &mut RecordStore<F>,
    buf: &mut [u8],
) -> (RecordStatus, usize) {
    let len = match store.load(buf) {
        Ok(n) => n,
        Err(StorageError::Empty) => {
            warn!("no record stored");
            return (RecordStatus::Missing, 0);
        }
        Err(e) => {
            error!("stored record unreadable: {:?}", e);
            return (RecordStatus::Unreadable(e), 0);
        }
    };
    let status = match record::decode(&buf[..len]) {
        Err(e) => {
            error!("stored record does not decode ({} bytes)", len);
            RecordStatus::Undecodable(e)
        }
        Ok(rec) => match record::validate(&rec) {
            Ok(()) => {
                info!("record of serial {} loaded", rec.identity.serial);
                RecordStatus::Valid(rec)
            }
            Err(e) => {
                error!("stored record of serial {} is invalid", rec.identity.serial);
                RecordStatus::Invalid(e)
            }
        },
    };
    (status, len)
}

/// Why [`commit_record`] refused or failed; in every case the stored record is unchanged or (for
/// `Storage`) the previous record is still the one loaded at the next boot.
#[derive(Clone, Debug, PartialEq)]
pub enum CommitError {
    /// The bytes are not an encoded record: nothing was written.
    Decode(DecodeError),
    /// The record is out of range: nothing was written.
    Invalid(ValidationError),
    /// Writing failed; the previous record stays in force.
    Storage(StorageError),
}

/// Decodes and validates `bytes` (an encoded record, e.g. an SDO download to 0x2000) and only
/// then stores them (on the "save" signature written to 0x1010). Returns the committed record.
pub fn commit_record<F: NorFlash>(
    store: &mut RecordStore<F>,
    bytes: &[u8],
) -> Result<ModuleRecord, CommitError> {
    let rec = record::decode(bytes).map_err(CommitError::Decode)?;
    record::validate(&rec).map_err(CommitError::Invalid)?;
    store.store(bytes).map_err(CommitError::Storage)?;
    info!("record of serial {} committed", rec.identity.serial);
    Ok(rec)
}
