//! Firmware update slots (CiA 302-3 program download): the image format, the boot decision and
//! the power-loss-safe install with rollback — one `no_std` module, the same code in the board's
//! bootloader, in the application (download, confirm) and in the simulator.
//!
//! # Flash regions ([`UpdateLayout`])
//! * **active** — the image that runs (the board executes it in place at `active + IMAGE_OFFSET`);
//! * **dfu** — the download slot: 0x1F50 streams the new image here;
//! * **backup** — the previous image, copied from *active* before *active* is overwritten, so a
//!   new image that never confirms can be rolled back;
//! * **state** — two erase sectors holding an append-only log of marks (below).
//!
//! # Image ([`ImageHeader`])
//! A slot holds `[64-byte header][0xFF up to IMAGE_OFFSET][program]`; an update file (`modrob
//! firmware pack`) is exactly those bytes, so a download writes byte `i` of the file at byte `i`
//! of the dfu slot. The header carries magic, format version, vendor-ID, product code, the
//! software identification (0x1F56), the program length and its CRC-32, and its own CRC-32. A slot
//! is *valid* when its header checks and the program's CRC-32, read back from flash, matches.
//!
//! # State log
//! Each state sector starts with an epoch word (sequence number); the sector with the newer
//! epoch is the current log. A mark is one 8-byte word `[0x4D, 0x55, kind, !kind, 0, 0, 0, 0]`,
//! appended to the first erased word. NOR programming only clears bits, so an interrupted
//! program of a mark leaves either the exact mark or a word that is no mark at all (a partially
//! programmed word has some of the required zero bits still set); the state is the *last valid*
//! mark. "Clear" (0x1F51 = 3) starts a new epoch in the other sector, so a cut during its erase
//! leaves the previous log in force.
//!
//! | last mark | the boot decision ([`boot`]) |
//! |---|---|
//! | none, `CONFIRMED`, `REVERTED`, `INSTALL_FAILED` | boot *active* if valid; else restore it from a valid *backup*; else no image |
//! | `INSTALL` (0x1F51 = 1 after a verified download) | dfu invalid → `INSTALL_FAILED`; else copy *active* → *backup*, verify, `BACKED_UP` |
//! | `BACKED_UP` | copy *dfu* → *active*, verify (else `INSTALL_FAILED`), `TRIAL`, boot the new image on trial |
//! | `TRIAL` (the trial boot ended without confirming) | copy *backup* → *active*, verify, `REVERTED` (rollback) |
//!
//! The application appends `CONFIRMED` once it runs ([`confirm`]). Every copy reads a source
//! that stays intact until the mark after it is written, so a power cut at any flash operation
//! redoes the interrupted step at the next boot; *active* is booted only after its CRC checked.

use crc::{CRC_32_ISO_HDLC, Crc};
use embedded_storage::nor_flash::{NorFlash, NorFlashErrorKind};

use crate::storage::FlashOp;

pub use protocol::image::{
    HEADER_LEN, IMAGE_FORMAT, IMAGE_MAGIC, IMAGE_OFFSET, ImageError, ImageHeader, crc32,
};

const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);
/// Read/copy chunk, bytes (a multiple of every supported write size).
const CHUNK: usize = 256;
/// Bytes of one state-log word.
const WORD: usize = 8;

/// A flash region, offsets in bytes from the flash's start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Region {
    /// First byte.
    pub base: u32,
    /// Length, bytes.
    pub len: u32,
}

/// Where the update slots live. The three slots have the same length; `state` is two erase
/// sectors. All bases and lengths are multiples of the erase size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UpdateLayout {
    /// The image that runs.
    pub active: Region,
    /// The download slot.
    pub dfu: Region,
    /// The previous image (rollback).
    pub backup: Region,
    /// The state log: two erase sectors.
    pub state: Region,
}

impl UpdateLayout {
    /// Largest program a slot holds, bytes.
    pub fn capacity(&self) -> u32 {
        self.active.len.saturating_sub(IMAGE_OFFSET)
    }

    /// Checks the geometry against flash `F` of `capacity` bytes.
    pub fn check<F: NorFlash>(&self, capacity: usize) -> Result<(), UpdateError> {
        let erase = F::ERASE_SIZE as u32;
        if F::WRITE_SIZE == 0
            || !WORD.is_multiple_of(F::WRITE_SIZE)
            || !CHUNK.is_multiple_of(F::WRITE_SIZE)
        {
            return Err(UpdateError::Geometry(
                "flash write size must divide 8 bytes",
            ));
        }
        let regions = [self.active, self.dfu, self.backup, self.state];
        for r in regions {
            if erase == 0 || !r.base.is_multiple_of(erase) || !r.len.is_multiple_of(erase) {
                return Err(UpdateError::Geometry(
                    "update regions must be multiples of the erase size",
                ));
            }
            if u64::from(r.base) + u64::from(r.len) > capacity as u64 {
                return Err(UpdateError::Geometry(
                    "update region past the flash capacity",
                ));
            }
        }
        if self.active.len != self.dfu.len || self.active.len != self.backup.len {
            return Err(UpdateError::Geometry(
                "the three slots must have the same length",
            ));
        }
        if self.active.len <= IMAGE_OFFSET {
            return Err(UpdateError::Geometry("slot too small for the header"));
        }
        if self.state.len != 2 * erase {
            return Err(UpdateError::Geometry(
                "the state region is two erase sectors",
            ));
        }
        for (i, a) in regions.iter().enumerate() {
            for b in &regions[i + 1..] {
                if a.base < b.base + b.len && b.base < a.base + a.len {
                    return Err(UpdateError::Geometry("update regions overlap"));
                }
            }
        }
        Ok(())
    }
}

/// A flash failure or an unusable layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateError {
    /// The flash driver failed at `offset`.
    Flash {
        op: FlashOp,
        offset: u32,
        kind: NorFlashErrorKind,
    },
    /// A copy read back different bytes at `offset`.
    Verify { offset: u32 },
    /// The state log's sector is full (cannot happen: an update appends at most 5 marks and
    /// every clear starts a new sector).
    LogFull,
    /// The layout does not fit the flash (which constraint).
    Geometry(&'static str),
}

#[cfg(feature = "defmt")]
impl defmt::Format for UpdateError {
    fn format(&self, f: defmt::Formatter) {
        match self {
            UpdateError::Flash { op, offset, .. } => {
                defmt::write!(f, "Flash {{ {}, offset {=u32:#x} }}", op, offset)
            }
            UpdateError::Verify { offset } => defmt::write!(f, "Verify {{ {=u32:#x} }}", offset),
            UpdateError::LogFull => defmt::write!(f, "LogFull"),
            UpdateError::Geometry(w) => defmt::write!(f, "Geometry({=str})", w),
        }
    }
}

impl core::fmt::Display for UpdateError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            UpdateError::Flash { op, offset, kind } => {
                write!(f, "flash {op:?} failed at offset {offset:#x}: {kind:?}")
            }
            UpdateError::Verify { offset } => write!(f, "flash read-back mismatch at {offset:#x}"),
            UpdateError::LogFull => write!(f, "update state log full"),
            UpdateError::Geometry(w) => write!(f, "update layout: {w}"),
        }
    }
}

fn ferr<E: embedded_storage::nor_flash::NorFlashError>(
    op: FlashOp,
    offset: u32,
    e: E,
) -> UpdateError {
    UpdateError::Flash {
        op,
        offset,
        kind: e.kind(),
    }
}

/// A mark of the state log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum Mark {
    /// Start requested after a verified download: install at the next boot.
    Install = 1,
    /// *active* copied to *backup* and verified.
    BackedUp = 2,
    /// The new image is in *active*, booted on trial.
    Trial = 3,
    /// The new image confirmed itself.
    Confirmed = 4,
    /// The trial boot did not confirm: the previous image was restored.
    Reverted = 5,
    /// The dfu slot was not valid at install time: nothing installed.
    InstallFailed = 6,
}

impl Mark {
    fn from_u8(k: u8) -> Option<Mark> {
        Some(match k {
            1 => Mark::Install,
            2 => Mark::BackedUp,
            3 => Mark::Trial,
            4 => Mark::Confirmed,
            5 => Mark::Reverted,
            6 => Mark::InstallFailed,
            _ => return None,
        })
    }

    fn word(self) -> [u8; WORD] {
        let k = self as u8;
        [0x4D, 0x55, k, !k, 0, 0, 0, 0]
    }

    fn parse(w: &[u8; WORD]) -> Option<Mark> {
        if w[0] != 0x4D || w[1] != 0x55 || w[3] != !w[2] || w[4..].iter().any(|&b| b != 0) {
            return None;
        }
        Mark::from_u8(w[2])
    }
}

fn epoch_word(seq: u16) -> [u8; WORD] {
    let s = seq.to_le_bytes();
    [0x4D, 0x45, s[0], s[1], !s[0], !s[1], 0, 0]
}

fn parse_epoch(w: &[u8; WORD]) -> Option<u16> {
    if w[0] != 0x4D || w[1] != 0x45 || w[4] != !w[2] || w[5] != !w[3] || w[6] != 0 || w[7] != 0 {
        return None;
    }
    Some(u16::from_le_bytes([w[2], w[3]]))
}

/// What the state log says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LogState {
    /// The current sector (0 or 1) and its epoch, if any sector has a valid epoch.
    pub current: Option<(u8, u16)>,
    /// The last valid mark of the current sector.
    pub last: Option<Mark>,
    /// Index of the first erased word after the last programmed one (appends go here).
    next_free: u32,
}

fn read_word<F: NorFlash>(flash: &mut F, at: u32) -> Result<[u8; WORD], UpdateError> {
    let mut w = [0u8; WORD];
    flash
        .read(at, &mut w)
        .map_err(|e| ferr(FlashOp::Read, at, e))?;
    Ok(w)
}

fn sector_base(l: &UpdateLayout, s: u8) -> u32 {
    l.state.base + u32::from(s) * (l.state.len / 2)
}

/// Reads the state log.
pub fn read_log<F: NorFlash>(flash: &mut F, l: &UpdateLayout) -> Result<LogState, UpdateError> {
    let mut epochs = [None; 2];
    for (s, e) in epochs.iter_mut().enumerate() {
        *e = parse_epoch(&read_word(flash, sector_base(l, s as u8))?);
    }
    let current = match epochs {
        [Some(a), Some(b)] => Some(if (b.wrapping_sub(a) as i16) > 0 {
            (1, b)
        } else {
            (0, a)
        }),
        [Some(a), None] => Some((0, a)),
        [None, Some(b)] => Some((1, b)),
        [None, None] => None,
    };
    let mut last = None;
    let mut next_free = 1;
    if let Some((s, _)) = current {
        let base = sector_base(l, s);
        let words = (l.state.len / 2) / WORD as u32;
        for i in 1..words {
            let w = read_word(flash, base + i * WORD as u32)?;
            if w.iter().all(|&b| b == 0xFF) {
                continue;
            }
            next_free = i + 1;
            if let Some(m) = Mark::parse(&w) {
                last = Some(m);
            }
        }
    }
    Ok(LogState {
        current,
        last,
        next_free,
    })
}

/// Starts a new epoch in the other state sector (an empty log: no update in progress).
pub fn new_epoch<F: NorFlash>(flash: &mut F, l: &UpdateLayout) -> Result<(), UpdateError> {
    let st = read_log(flash, l)?;
    let (target, seq) = match st.current {
        Some((s, e)) => (1 - s, e.wrapping_add(1)),
        None => (0, 1),
    };
    let base = sector_base(l, target);
    let end = base + l.state.len / 2;
    flash
        .erase(base, end)
        .map_err(|e| ferr(FlashOp::Erase, base, e))?;
    flash
        .write(base, &epoch_word(seq))
        .map_err(|e| ferr(FlashOp::Write, base, e))?;
    Ok(())
}

/// Appends `m` to the state log.
pub fn append<F: NorFlash>(flash: &mut F, l: &UpdateLayout, m: Mark) -> Result<(), UpdateError> {
    let mut st = read_log(flash, l)?;
    if st.current.is_none() {
        new_epoch(flash, l)?;
        st = read_log(flash, l)?;
    }
    let Some((s, _)) = st.current else {
        return Err(UpdateError::Verify {
            offset: l.state.base,
        });
    };
    let words = (l.state.len / 2) / WORD as u32;
    if st.next_free >= words {
        return Err(UpdateError::LogFull);
    }
    let at = sector_base(l, s) + st.next_free * WORD as u32;
    flash
        .write(at, &m.word())
        .map_err(|e| ferr(FlashOp::Write, at, e))?;
    debug!("update mark {} at {:#x}", m as u8, at);
    Ok(())
}

/// Reads and checks the image in `slot`: header and program CRC (read back from flash).
/// `Ok(Err(_))`: the slot holds no valid image, and why.
pub fn verify_slot<F: NorFlash>(
    flash: &mut F,
    slot: Region,
) -> Result<Result<ImageHeader, ImageError>, UpdateError> {
    let mut h = [0u8; HEADER_LEN];
    flash
        .read(slot.base, &mut h)
        .map_err(|e| ferr(FlashOp::Read, slot.base, e))?;
    let hdr = match ImageHeader::parse(&h, slot.len.saturating_sub(IMAGE_OFFSET)) {
        Ok(x) => x,
        Err(e) => return Ok(Err(e)),
    };
    let mut digest = CRC32.digest();
    let mut chunk = [0u8; CHUNK];
    let mut done = 0u32;
    while done < hdr.length {
        let n = (hdr.length - done).min(CHUNK as u32) as usize;
        let at = slot.base + IMAGE_OFFSET + done;
        flash
            .read(at, &mut chunk[..n])
            .map_err(|e| ferr(FlashOp::Read, at, e))?;
        digest.update(&chunk[..n]);
        done += n as u32;
    }
    let computed = digest.finalize();
    if computed != hdr.crc {
        return Ok(Err(ImageError::ProgramCrc {
            stored: hdr.crc,
            computed,
        }));
    }
    Ok(Ok(hdr))
}

/// Copies the image `hdr` (valid in `from`) to `to`: erases what it needs, programs the program
/// first and the header page last, skipping erased words, and reads every chunk back.
fn copy_slot<F: NorFlash>(
    flash: &mut F,
    from: Region,
    to: Region,
    hdr: &ImageHeader,
) -> Result<(), UpdateError> {
    let erase = F::ERASE_SIZE as u32;
    let total = IMAGE_OFFSET + hdr.length;
    let erase_end = to.base + total.div_ceil(erase) * erase;
    flash
        .erase(to.base, erase_end)
        .map_err(|e| ferr(FlashOp::Erase, to.base, e))?;
    let total_w = total.div_ceil(F::WRITE_SIZE as u32) * F::WRITE_SIZE as u32;
    let mut chunk = [0u8; CHUNK];
    let mut back = [0u8; CHUNK];
    // The program (from IMAGE_OFFSET) first, the header page last.
    for (a, b) in [(IMAGE_OFFSET, total_w), (0, IMAGE_OFFSET)] {
        let mut start = a;
        while start < b {
            let end = (start + CHUNK as u32).min(b);
            let n = (end - start) as usize;
            let src = from.base + start;
            flash
                .read(src, &mut chunk[..n])
                .map_err(|e| ferr(FlashOp::Read, src, e))?;
            let ws = F::WRITE_SIZE;
            for w in (0..n).step_by(ws) {
                let word = &chunk[w..w + ws];
                if word.iter().all(|&x| x == 0xFF) {
                    continue;
                }
                let dst = to.base + start + w as u32;
                flash
                    .write(dst, word)
                    .map_err(|e| ferr(FlashOp::Write, dst, e))?;
            }
            let dst = to.base + start;
            flash
                .read(dst, &mut back[..n])
                .map_err(|e| ferr(FlashOp::Read, dst, e))?;
            if back[..n] != chunk[..n] {
                return Err(UpdateError::Verify { offset: dst });
            }
            start = end;
        }
    }
    Ok(())
}

/// What the boot decision did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BootOutcome {
    /// *active* booted as it was.
    Normal,
    /// A new image was installed and boots on trial (it must [`confirm`]).
    Installed,
    /// The trial image did not confirm: the previous image was restored.
    RolledBack,
    /// An install was requested but the dfu slot was not valid: the old image boots.
    InstallFailed,
    /// *active* was not valid and was restored from *backup*.
    Restored,
}

/// The image the boot decision chose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Boot {
    /// Header of the (verified) image in *active*.
    pub image: ImageHeader,
    /// It runs on trial: [`confirm`] it, or the next boot rolls it back.
    pub trial: bool,
    /// What happened on the way.
    pub outcome: BootOutcome,
}

/// The boot decision (run by the bootloader before it starts *active*, and by the simulator at
/// every power-on). `Ok(None)`: no valid image anywhere — nothing may run. A flash error (e.g.
/// a power cut) ends it early; running it again continues where it stopped.
pub fn boot<F: NorFlash>(flash: &mut F, l: &UpdateLayout) -> Result<Option<Boot>, UpdateError> {
    let mut outcome = BootOutcome::Normal;
    // Each pass appends a mark or returns; at most INSTALL → BACKED_UP → TRIAL, or TRIAL →
    // REVERTED → boot, or INSTALL → INSTALL_FAILED → boot.
    for _ in 0..6 {
        let st = read_log(flash, l)?;
        match st.last {
            None | Some(Mark::Confirmed | Mark::Reverted | Mark::InstallFailed) => {
                if st.last == Some(Mark::Reverted) && outcome == BootOutcome::Normal {
                    outcome = BootOutcome::RolledBack;
                }
                if st.last == Some(Mark::InstallFailed) && outcome == BootOutcome::Normal {
                    outcome = BootOutcome::InstallFailed;
                }
                if let Ok(image) = verify_slot(flash, l.active)? {
                    return Ok(Some(Boot {
                        image,
                        trial: false,
                        outcome,
                    }));
                }
                let Ok(old) = verify_slot(flash, l.backup)? else {
                    error!("no valid firmware image in active or backup");
                    return Ok(None);
                };
                warn!("active image invalid: restoring the backup");
                copy_slot(flash, l.backup, l.active, &old)?;
                if outcome == BootOutcome::Normal {
                    outcome = BootOutcome::Restored;
                }
                if let Ok(image) = verify_slot(flash, l.active)? {
                    return Ok(Some(Boot {
                        image,
                        trial: false,
                        outcome,
                    }));
                }
                return Ok(None);
            }
            Some(Mark::Install) => {
                if verify_slot(flash, l.dfu)?.is_err() {
                    warn!("install requested but the dfu slot is not valid");
                    append(flash, l, Mark::InstallFailed)?;
                    continue;
                }
                if let Ok(old) = verify_slot(flash, l.active)? {
                    copy_slot(flash, l.active, l.backup, &old)?;
                    if verify_slot(flash, l.backup)? != Ok(old) {
                        return Err(UpdateError::Verify {
                            offset: l.backup.base,
                        });
                    }
                }
                append(flash, l, Mark::BackedUp)?;
            }
            Some(Mark::BackedUp) => {
                let Ok(new) = verify_slot(flash, l.dfu)? else {
                    append(flash, l, Mark::InstallFailed)?;
                    continue;
                };
                copy_slot(flash, l.dfu, l.active, &new)?;
                if verify_slot(flash, l.active)? != Ok(new) {
                    append(flash, l, Mark::InstallFailed)?;
                    continue;
                }
                append(flash, l, Mark::Trial)?;
                info!("new image {:#x} installed, boots on trial", new.software_id);
                return Ok(Some(Boot {
                    image: new,
                    trial: true,
                    outcome: BootOutcome::Installed,
                }));
            }
            Some(Mark::Trial) => {
                warn!("the new image did not confirm: rolling back");
                if let Ok(old) = verify_slot(flash, l.backup)? {
                    copy_slot(flash, l.backup, l.active, &old)?;
                    if verify_slot(flash, l.active)? != Ok(old) {
                        return Err(UpdateError::Verify {
                            offset: l.active.base,
                        });
                    }
                }
                append(flash, l, Mark::Reverted)?;
                outcome = BootOutcome::RolledBack;
            }
        }
    }
    Err(UpdateError::Geometry("boot decision did not settle"))
}

/// What the application sees at start-up ([`inspect`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UpdateStatus {
    /// The running image (*active*), if valid.
    pub image: Option<ImageHeader>,
    /// The last mark of the state log.
    pub last: Option<Mark>,
}

/// Reads the running image's header and the state log (no writes).
pub fn inspect<F: NorFlash>(flash: &mut F, l: &UpdateLayout) -> Result<UpdateStatus, UpdateError> {
    let image = verify_slot(flash, l.active)?.ok();
    let last = read_log(flash, l)?.last;
    Ok(UpdateStatus { image, last })
}

/// The running image confirms itself (only meaningful while the log says `TRIAL`).
pub fn confirm<F: NorFlash>(flash: &mut F, l: &UpdateLayout) -> Result<(), UpdateError> {
    if read_log(flash, l)?.last == Some(Mark::Trial) {
        append(flash, l, Mark::Confirmed)?;
        info!("running image confirmed");
    }
    Ok(())
}

/// "Clear program" (0x1F51 = 3): invalidates the dfu slot (erases its header sector) and starts
/// a new, empty state log. Refused (`Ok(false)`) while the log says an install or a trial is
/// in progress.
pub fn clear<F: NorFlash>(flash: &mut F, l: &UpdateLayout) -> Result<bool, UpdateError> {
    let st = read_log(flash, l)?;
    if matches!(st.last, Some(Mark::Install | Mark::BackedUp | Mark::Trial)) {
        return Ok(false);
    }
    let end = l.dfu.base + F::ERASE_SIZE as u32;
    flash
        .erase(l.dfu.base, end)
        .map_err(|e| ferr(FlashOp::Erase, l.dfu.base, e))?;
    new_epoch(flash, l)?;
    Ok(true)
}

/// "Start program" after a download (0x1F51 = 1): checks the dfu slot once more and appends
/// `INSTALL`. Returns the image to be installed at the next boot, or why the slot is not valid.
pub fn request_install<F: NorFlash>(
    flash: &mut F,
    l: &UpdateLayout,
) -> Result<Result<ImageHeader, ImageError>, UpdateError> {
    let h = verify_slot(flash, l.dfu)?;
    if h.is_ok() {
        append(flash, l, Mark::Install)?;
    }
    Ok(h)
}

/// Why a download to the dfu slot was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DownloadError {
    /// The header (first 64 bytes) is not valid (and why).
    Header(ImageError),
    /// The announced or delivered size disagrees with the header (`expected` bytes).
    Size { expected: u64, got: u64 },
    /// The image read back from flash does not verify.
    Verify(ImageError),
    /// Data arrived out of order (`offset` expected).
    Order { expected: u32, got: u32 },
    /// Flash failed.
    Flash(UpdateError),
}

/// Streams a download into the dfu slot without buffering the image: 64 bytes of RAM, each
/// erase sector erased just before its first byte is programmed; at the end the whole slot is
/// read back and verified ([`verify_slot`]).
#[derive(Clone, Copy, Debug)]
pub struct DfuWriter {
    buf: [u8; HEADER_LEN],
    buf_len: usize,
    /// Slot offset of `buf[0]`.
    buf_off: u32,
    /// Slot bytes erased so far (from 0).
    erased: u32,
    header: Option<ImageHeader>,
    announced: Option<u64>,
}

impl Default for DfuWriter {
    fn default() -> Self {
        DfuWriter {
            buf: [0xFF; HEADER_LEN],
            buf_len: 0,
            buf_off: 0,
            erased: 0,
            header: None,
            announced: None,
        }
    }
}

impl DfuWriter {
    /// A download of `size` bytes (if announced) starts.
    pub fn begin(&mut self, size: Option<usize>, l: &UpdateLayout) -> Result<(), DownloadError> {
        *self = DfuWriter::default();
        if let Some(s) = size {
            let cap = u64::from(l.dfu.len);
            if s as u64 > cap || (s as u64) < u64::from(IMAGE_OFFSET) {
                return Err(DownloadError::Size {
                    expected: cap,
                    got: s as u64,
                });
            }
        }
        self.announced = size.map(|s| s as u64);
        Ok(())
    }

    /// Bytes received so far.
    pub fn received(&self) -> u32 {
        self.buf_off + self.buf_len as u32
    }

    /// The header, once its 64 bytes arrived.
    pub fn header(&self) -> Option<ImageHeader> {
        self.header
    }

    /// `data` at `offset` (in order). With `last`, returns the verified header.
    pub fn write<F: NorFlash>(
        &mut self,
        flash: &mut F,
        l: &UpdateLayout,
        offset: usize,
        data: &[u8],
        last: bool,
    ) -> Result<Option<ImageHeader>, DownloadError> {
        if offset as u64 != u64::from(self.received()) {
            return Err(DownloadError::Order {
                expected: self.received(),
                got: offset as u32,
            });
        }
        let mut rest = data;
        while !rest.is_empty() {
            let n = (HEADER_LEN - self.buf_len).min(rest.len());
            self.buf[self.buf_len..self.buf_len + n].copy_from_slice(&rest[..n]);
            self.buf_len += n;
            rest = &rest[n..];
            if self.buf_len == HEADER_LEN {
                self.flush(flash, l)?;
            }
        }
        if !last {
            return Ok(None);
        }
        let got = u64::from(self.received());
        if self.buf_len > 0 {
            self.flush(flash, l)?;
        }
        let Some(h) = self.header else {
            return Err(DownloadError::Size {
                expected: u64::from(IMAGE_OFFSET),
                got,
            });
        };
        if got != h.image_len() {
            return Err(DownloadError::Size {
                expected: h.image_len(),
                got,
            });
        }
        match verify_slot(flash, l.dfu).map_err(DownloadError::Flash)? {
            Ok(v) if v == h => Ok(Some(h)),
            Ok(_) => Err(DownloadError::Verify(ImageError::HeaderCrc {
                stored: 0,
                computed: 0,
            })),
            Err(e) => Err(DownloadError::Verify(e)),
        }
    }

    fn flush<F: NorFlash>(&mut self, flash: &mut F, l: &UpdateLayout) -> Result<(), DownloadError> {
        if self.buf_off == 0 {
            let mut h = [0xFFu8; HEADER_LEN];
            h[..self.buf_len].copy_from_slice(&self.buf[..self.buf_len]);
            let hdr = ImageHeader::parse(&h, l.capacity()).map_err(DownloadError::Header)?;
            if let Some(a) = self.announced
                && a != hdr.image_len()
            {
                return Err(DownloadError::Size {
                    expected: hdr.image_len(),
                    got: a,
                });
            }
            self.header = Some(hdr);
        }
        let end = self.buf_off + self.buf_len as u32;
        if let Some(h) = self.header
            && u64::from(end) > h.image_len()
        {
            return Err(DownloadError::Size {
                expected: h.image_len(),
                got: u64::from(end),
            });
        }
        let erase = F::ERASE_SIZE as u32;
        while self.erased < end {
            let at = l.dfu.base + self.erased;
            flash
                .erase(at, at + erase)
                .map_err(|e| DownloadError::Flash(ferr(FlashOp::Erase, at, e)))?;
            self.erased += erase;
        }
        let ws = F::WRITE_SIZE;
        let padded = self.buf_len.div_ceil(ws) * ws;
        self.buf[self.buf_len..].fill(0xFF);
        for w in (0..padded).step_by(ws) {
            let word = &self.buf[w..w + ws];
            if word.iter().all(|&b| b == 0xFF) {
                continue;
            }
            let at = l.dfu.base + self.buf_off + w as u32;
            flash
                .write(at, word)
                .map_err(|e| DownloadError::Flash(ferr(FlashOp::Write, at, e)))?;
        }
        self.buf_off = end;
        self.buf_len = 0;
        self.buf.fill(0xFF);
        Ok(())
    }
}

/// Writes a complete image (`header`, then `program` at [`IMAGE_OFFSET`]) into `slot` — what a
/// factory programmer leaves in *active* (used by the simulator and tests).
pub fn write_image<F: NorFlash>(
    flash: &mut F,
    slot: Region,
    header: &ImageHeader,
    program: &[u8],
) -> Result<(), UpdateError> {
    let mut w = DfuWriter::default();
    let l = UpdateLayout {
        active: slot,
        dfu: slot,
        backup: slot,
        state: slot,
    };
    let map = |e: DownloadError| match e {
        DownloadError::Flash(f) => f,
        _ => UpdateError::Verify { offset: slot.base },
    };
    let mut head = [0xFFu8; IMAGE_OFFSET as usize];
    head[..HEADER_LEN].copy_from_slice(&header.to_bytes());
    w.write(flash, &l, 0, &head, false).map_err(map)?;
    w.write(flash, &l, IMAGE_OFFSET as usize, program, true)
        .map_err(map)?;
    Ok(())
}
