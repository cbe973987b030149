//! A NOR flash model with power-loss injection.
//!
//! Semantics of real NOR flash (e.g. the STM32G4's 2 KiB pages, 64-bit "double word" programming):
//! * erase sets a whole sector (erase unit) to 0xFF;
//! * programming can only clear bits: the stored word becomes `old & new`;
//! * writes are word-aligned (`WRITE` bytes), erases sector-aligned (`ERASE` bytes).
//!
//! Power loss: [`SimFlash::cut_power_after`] arms a cut after `n` more *operations* (one operation =
//! programming one word, or erasing one sector). The operation that would exceed the budget is
//! interrupted: in [`CutMode::Clean`] it leaves no trace, in [`CutMode::Garbage`] a seeded random
//! part of it happens — a word with only some of its bits cleared, a sector with some bytes erased
//! and others left with random bits set. From then on every access fails with
//! [`SimFlashError::PowerLoss`] until [`SimFlash::power_on`], like a chip that lost its supply.

use embedded_storage::nor_flash::{
    ErrorType, NorFlash, NorFlashError, NorFlashErrorKind, ReadNorFlash,
};

use crate::rng::SimRng;

/// What an interrupted operation leaves behind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CutMode {
    /// The interrupted operation leaves no trace.
    Clean,
    /// The interrupted operation is partially done, decided by a [`SimRng`] with this seed.
    Garbage { seed: u64 },
}

/// Errors of [`SimFlash`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimFlashError {
    /// Offset or length not aligned to the write (or erase) size.
    NotAligned { offset: u32, len: u32 },
    /// Access beyond the capacity.
    OutOfBounds { offset: u32, len: u32 },
    /// The chip lost power (injected); call [`SimFlash::power_on`].
    PowerLoss,
}

impl NorFlashError for SimFlashError {
    fn kind(&self) -> NorFlashErrorKind {
        match self {
            SimFlashError::NotAligned { .. } => NorFlashErrorKind::NotAligned,
            SimFlashError::OutOfBounds { .. } => NorFlashErrorKind::OutOfBounds,
            SimFlashError::PowerLoss => NorFlashErrorKind::Other,
        }
    }
}

impl core::fmt::Display for SimFlashError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            SimFlashError::NotAligned { offset, len } => {
                write!(f, "flash access at {offset:#x} (+{len}) not aligned")
            }
            SimFlashError::OutOfBounds { offset, len } => {
                write!(f, "flash access at {offset:#x} (+{len}) out of bounds")
            }
            SimFlashError::PowerLoss => write!(f, "flash lost power"),
        }
    }
}

impl std::error::Error for SimFlashError {}

/// NOR flash of `capacity` bytes, programmed in `WRITE`-byte words, erased in `ERASE`-byte sectors.
/// Defaults: 8-byte words, 2 KiB sectors (STM32G4 dual-bank).
#[derive(Clone, Debug)]
pub struct SimFlash<const WRITE: usize = 8, const ERASE: usize = 2048> {
    mem: Vec<u8>,
    ops: u64,
    budget: Option<u64>,
    mode: CutMode,
    rng: SimRng,
    dead: bool,
    erase_counts: Vec<u32>,
}

impl<const WRITE: usize, const ERASE: usize> SimFlash<WRITE, ERASE> {
    /// An erased flash of `sectors` sectors.
    pub fn new(sectors: usize) -> Self {
        assert!(
            WRITE > 0 && ERASE > 0 && ERASE.is_multiple_of(WRITE),
            "bad geometry"
        );
        SimFlash {
            mem: vec![0xFF; sectors * ERASE],
            ops: 0,
            budget: None,
            mode: CutMode::Clean,
            rng: SimRng::new(0),
            dead: false,
            erase_counts: vec![0; sectors],
        }
    }

    /// Raw contents (for inspection and corruption in tests).
    pub fn bytes(&self) -> &[u8] {
        &self.mem
    }

    /// Raw contents, mutable: inject bit flips or simulate retention loss.
    pub fn bytes_mut(&mut self) -> &mut [u8] {
        &mut self.mem
    }

    /// Operations (word programs + sector erases) completed so far.
    pub fn ops(&self) -> u64 {
        self.ops
    }

    /// How often each sector was erased (wear).
    pub fn erase_counts(&self) -> &[u32] {
        &self.erase_counts
    }

    /// Arms a power cut: `n` more operations complete, the next one is interrupted per `mode`.
    pub fn cut_power_after(&mut self, n: u64, mode: CutMode) {
        self.budget = Some(n);
        self.mode = mode;
        if let CutMode::Garbage { seed } = mode {
            self.rng = SimRng::new(seed);
        }
    }

    /// Whether an injected power loss has happened (and no `power_on` since).
    pub fn is_dead(&self) -> bool {
        self.dead
    }

    /// Restores power (a reboot): contents are kept, any armed cut is disarmed.
    pub fn power_on(&mut self) {
        self.dead = false;
        self.budget = None;
    }

    /// Consumes one operation from the budget; `false` if this one is interrupted.
    fn step(&mut self) -> bool {
        match &mut self.budget {
            Some(0) => {
                self.dead = true;
                self.budget = None;
                false
            }
            Some(n) => {
                *n -= 1;
                self.ops += 1;
                true
            }
            None => {
                self.ops += 1;
                true
            }
        }
    }

    fn check(&self, offset: u32, len: usize, align: usize) -> Result<(), SimFlashError> {
        if self.dead {
            return Err(SimFlashError::PowerLoss);
        }
        let (o, l) = (offset as usize, len);
        if !o.is_multiple_of(align) || !l.is_multiple_of(align) {
            return Err(SimFlashError::NotAligned {
                offset,
                len: len as u32,
            });
        }
        if o.checked_add(l).is_none_or(|end| end > self.mem.len()) {
            return Err(SimFlashError::OutOfBounds {
                offset,
                len: len as u32,
            });
        }
        Ok(())
    }
}

impl<const WRITE: usize, const ERASE: usize> ErrorType for SimFlash<WRITE, ERASE> {
    type Error = SimFlashError;
}

impl<const WRITE: usize, const ERASE: usize> ReadNorFlash for SimFlash<WRITE, ERASE> {
    const READ_SIZE: usize = 1;

    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), SimFlashError> {
        self.check(offset, bytes.len(), 1)?;
        let o = offset as usize;
        bytes.copy_from_slice(&self.mem[o..o + bytes.len()]);
        Ok(())
    }

    fn capacity(&self) -> usize {
        self.mem.len()
    }
}

impl<const WRITE: usize, const ERASE: usize> NorFlash for SimFlash<WRITE, ERASE> {
    const WRITE_SIZE: usize = WRITE;
    const ERASE_SIZE: usize = ERASE;

    fn erase(&mut self, from: u32, to: u32) -> Result<(), SimFlashError> {
        if to < from {
            return Err(SimFlashError::OutOfBounds {
                offset: from,
                len: 0,
            });
        }
        self.check(from, (to - from) as usize, ERASE)?;
        for sector in (from as usize / ERASE)..(to as usize / ERASE) {
            let range = sector * ERASE..(sector + 1) * ERASE;
            if !self.step() {
                if let CutMode::Garbage { .. } = self.mode {
                    // Partially erased: each byte erased, untouched, or with random bits set.
                    for i in range {
                        match self.rng.below(3) {
                            0 => self.mem[i] = 0xFF,
                            1 => {}
                            _ => self.mem[i] |= self.rng.next_u64() as u8,
                        }
                    }
                }
                return Err(SimFlashError::PowerLoss);
            }
            self.mem[range].fill(0xFF);
            self.erase_counts[sector] += 1;
        }
        Ok(())
    }

    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), SimFlashError> {
        self.check(offset, bytes.len(), WRITE)?;
        let base = offset as usize;
        for (w, word) in bytes.chunks(WRITE).enumerate() {
            let at = base + w * WRITE;
            if !self.step() {
                if let CutMode::Garbage { .. } = self.mode {
                    // Partially programmed: a random subset of the bits to clear is cleared.
                    for (i, &b) in word.iter().enumerate() {
                        let mask = self.rng.next_u64() as u8;
                        self.mem[at + i] &= b | mask;
                    }
                }
                return Err(SimFlashError::PowerLoss);
            }
            for (i, &b) in word.iter().enumerate() {
                self.mem[at + i] &= b;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn program_only_clears_bits_and_erase_restores() {
        let mut f = SimFlash::<4, 64>::new(2);
        f.write(0, &[0x0F, 0xF0, 0xAA, 0x55]).unwrap();
        f.write(0, &[0xFF, 0x3C, 0xFF, 0xFF]).unwrap();
        assert_eq!(&f.bytes()[..4], &[0x0F, 0x30, 0xAA, 0x55]);
        f.erase(0, 64).unwrap();
        assert!(f.bytes()[..64].iter().all(|&b| b == 0xFF));
        assert_eq!(f.erase_counts(), &[1, 0]);
    }

    #[test]
    fn alignment_and_bounds_are_enforced() {
        let mut f = SimFlash::<4, 64>::new(1);
        assert_eq!(
            f.write(2, &[0; 4]),
            Err(SimFlashError::NotAligned { offset: 2, len: 4 })
        );
        assert_eq!(
            f.write(0, &[0; 3]),
            Err(SimFlashError::NotAligned { offset: 0, len: 3 })
        );
        assert_eq!(
            f.erase(0, 32),
            Err(SimFlashError::NotAligned { offset: 0, len: 32 })
        );
        assert_eq!(
            f.write(64, &[0; 4]),
            Err(SimFlashError::OutOfBounds { offset: 64, len: 4 })
        );
    }

    #[test]
    fn clean_cut_stops_after_budget_and_blocks_until_power_on() {
        let mut f = SimFlash::<4, 64>::new(1);
        f.cut_power_after(2, CutMode::Clean);
        assert_eq!(f.write(0, &[0; 16]), Err(SimFlashError::PowerLoss));
        assert_eq!(&f.bytes()[..8], &[0; 8]);
        assert!(f.bytes()[8..].iter().all(|&b| b == 0xFF));
        let mut b = [0u8; 1];
        assert_eq!(f.read(0, &mut b), Err(SimFlashError::PowerLoss));
        f.power_on();
        f.read(0, &mut b).unwrap();
        assert_eq!(f.ops(), 2);
    }

    #[test]
    fn garbage_cut_partially_programs_only_the_interrupted_word() {
        let mut f = SimFlash::<4, 64>::new(1);
        f.cut_power_after(1, CutMode::Garbage { seed: 7 });
        assert_eq!(f.write(0, &[0; 12]), Err(SimFlashError::PowerLoss));
        assert_eq!(&f.bytes()[..4], &[0; 4]);
        // Word 1 partially cleared (some bits still set), word 2 untouched.
        assert!(f.bytes()[4..8].iter().any(|&b| b != 0));
        assert!(f.bytes()[8..].iter().all(|&b| b == 0xFF));
    }
}
