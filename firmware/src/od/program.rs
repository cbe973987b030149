//! The CiA 302-3 program objects of the dictionary: program control 0x1F51:1 (stop, start,
//! reset, clear), the download 0x1F50:1 into the dfu slot ([`crate::update`]), flash status
//! 0x1F57:1 ([`flash_status`]).

use protocol::nmt::NmtState;
use protocol::od::AbortCode;

use super::{
    Change, Dict, PROGRAM_CLEAR, PROGRAM_RESET, PROGRAM_START, PROGRAM_STOP, flash_status,
};
use crate::hal::NorFlash;
use crate::update::{self, DownloadError, ImageError};

impl<F: NorFlash> Dict<F> {
    /// 0x1F57:1: the stored status plus the live bits.
    pub(crate) fn flash_status(&self) -> u32 {
        let mut v = self.flash_status;
        if self.dfu_active {
            v |= flash_status::IN_PROGRESS;
        }
        if self.dfu_ready.is_some() {
            v |= flash_status::READY;
        }
        v
    }

    pub(crate) fn set_flash_error(&mut self, code: u32) {
        self.flash_status = (self.flash_status & !flash_status::ERROR_MASK)
            | ((code << 1) & flash_status::ERROR_MASK);
    }

    /// May the program be stopped, cleared or downloaded now? Pre-operational, drive disabled.
    pub(super) fn program_access(&self) -> Result<(), AbortCode> {
        if self.update.is_none() || self.store.is_none() {
            return Err(AbortCode::UnsupportedAccess);
        }
        if self.nmt != NmtState::PreOperational || self.cia.power_enabled() {
            return Err(AbortCode::CannotStoreDeviceState);
        }
        Ok(())
    }

    /// A write to 0x1F51:1 (CiA 302-3 program control).
    pub(super) fn program_control(&mut self, v: u32) -> Result<Option<Change>, AbortCode> {
        self.program_access()?;
        let (Some(l), Some(store)) = (self.update, self.store.as_mut()) else {
            return Err(AbortCode::UnsupportedAccess);
        };
        match v {
            PROGRAM_STOP => {
                self.program_running = false;
                info!("program stopped for download");
                Ok(Some(Change::ProgramStopped))
            }
            PROGRAM_START => {
                let Some(expected) = self.dfu_ready else {
                    // Nothing downloaded since the stop: the program resumes.
                    self.program_running = true;
                    return Ok(None);
                };
                match update::request_install(store.flash_mut(), &l) {
                    Ok(Ok(h)) if h == expected => {
                        info!(
                            "program start: image {:#x} installs at reset",
                            h.software_id
                        );
                        Ok(Some(Change::Reset))
                    }
                    Ok(_) => {
                        // The slot changed since it verified: refuse, keep the old program.
                        self.dfu_ready = None;
                        self.set_flash_error(flash_status::ERR_NO_PROGRAM);
                        Err(AbortCode::CannotStore)
                    }
                    Err(_) => {
                        self.set_flash_error(flash_status::ERR_WRITE);
                        Err(AbortCode::HardwareError)
                    }
                }
            }
            PROGRAM_RESET => Ok(Some(Change::Reset)),
            PROGRAM_CLEAR => {
                if self.program_running {
                    return Err(AbortCode::CannotStoreDeviceState);
                }
                match update::clear(store.flash_mut(), &l) {
                    Ok(true) => {
                        self.dfu_ready = None;
                        self.flash_status = 0;
                        Ok(None)
                    }
                    Ok(false) => Err(AbortCode::CannotStoreDeviceState),
                    Err(_) => {
                        self.set_flash_error(flash_status::ERR_WRITE);
                        Err(AbortCode::HardwareError)
                    }
                }
            }
            _ => Err(AbortCode::InvalidValue),
        }
    }

    /// The SDO abort and the 0x1F57 error code of a refused download.
    pub(super) fn download_failed(&mut self, e: DownloadError) -> AbortCode {
        use flash_status as fs;
        self.dfu_active = false;
        self.dfu_ready = None;
        let (code, abort) = match e {
            DownloadError::Header(ImageError::BadMagic { .. } | ImageError::Format { .. }) => {
                (fs::ERR_FORMAT_UNKNOWN, AbortCode::InvalidValue)
            }
            DownloadError::Header(ImageError::TooLong { .. }) => {
                (fs::ERR_ADDRESS, AbortCode::LengthTooHigh)
            }
            DownloadError::Header(_) | DownloadError::Verify(_) => {
                (fs::ERR_FORMAT, AbortCode::CannotStore)
            }
            DownloadError::Size { expected, got } => (
                fs::ERR_ADDRESS,
                if got > expected {
                    AbortCode::LengthTooHigh
                } else {
                    AbortCode::LengthTooLow
                },
            ),
            DownloadError::Order { .. } => (fs::ERR_FORMAT, AbortCode::General),
            DownloadError::Flash(_) => (fs::ERR_WRITE, AbortCode::HardwareError),
        };
        warn!("program download refused: 0x1F57 error {}", code);
        self.set_flash_error(code);
        abort
    }
}
