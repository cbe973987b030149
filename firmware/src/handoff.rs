//! The bootloader's job, as a library so the target-ISA harness runs the same code: run the boot
//! decision ([`crate::update::boot`]: pending install, rollback, restore), check the chosen
//! image's vector table, and start it.
//!
//! [`decide`] is sans-IO over any [`NorFlash`]; [`start`] (Arm bare metal only) sets VTOR to the
//! application's vector table, loads MSP from its word 0 and branches to its reset vector (word
//! 1). The bootloader starts nothing unless [`decide`] said [`Start`]: the image's header and
//! program CRC-32 checked (read back from flash), its vector table 512-byte aligned, its initial
//! stack pointer inside RAM and 8-byte aligned, its reset vector a Thumb address inside the
//! program. A half-written or damaged image is never started.

use core::ops::Range;

use embedded_storage::nor_flash::NorFlash;

use crate::storage::FlashOp;
use crate::update::{self, Boot, IMAGE_OFFSET, UpdateError, UpdateLayout};

/// VTOR alignment, bytes: the vector table's size rounded up to a power of two (118 words on
/// the STM32G474 → 128 words; Armv7-M requires at least 128 bytes).
pub const VECTOR_ALIGN: u32 = 512;

/// What the bootloader starts: the application's vector table and its first two words.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Start {
    /// The image the boot decision chose (header, trial, what happened).
    pub boot: Boot,
    /// Absolute address of the vector table (what VTOR gets).
    pub table: u32,
    /// Initial main stack pointer (word 0 of the table).
    pub stack: u32,
    /// Reset vector (word 1), Thumb bit set.
    pub reset: u32,
}

/// Why the vector table of a verified image is not startable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum VectorError {
    /// The table's address is not a multiple of [`VECTOR_ALIGN`].
    Misaligned { table: u32 },
    /// Word 0 (initial stack pointer) is outside RAM or not 8-byte aligned.
    StackPointer { table: u32, sp: u32 },
    /// Word 1 (reset vector) is not a Thumb address inside the program.
    ResetVector { table: u32, reset: u32 },
}

/// Why the bootloader stays (starts nothing).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// No valid image in *active* or *backup* (blank, bad header, bad program CRC).
    NoImage,
    /// The boot decision failed on a flash error (running it again continues where it stopped).
    Flash(UpdateError),
    /// The verified image's vector table cannot be started. With `trial` (a just installed
    /// image), a reset rolls it back: the next boot decision finds it unconfirmed.
    Vectors { error: VectorError, trial: bool },
}

impl core::fmt::Display for VectorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            VectorError::Misaligned { table } => write!(
                f,
                "vector table at {table:#010x} is not {VECTOR_ALIGN}-byte aligned"
            ),
            VectorError::StackPointer { table, sp } => write!(
                f,
                "vector table at {table:#010x}, word 0: initial stack pointer {sp:#010x} outside RAM or not 8-byte aligned"
            ),
            VectorError::ResetVector { table, reset } => write!(
                f,
                "vector table at {table:#010x}, word 1: reset vector {reset:#010x} is not a Thumb address in the program"
            ),
        }
    }
}

impl core::fmt::Display for Refusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Refusal::NoImage => write!(f, "no valid firmware image in the active or backup slot"),
            Refusal::Flash(e) => write!(f, "boot decision failed: {e}"),
            Refusal::Vectors { error, trial } => {
                write!(f, "{error}")?;
                if *trial {
                    write!(f, " (new image on trial: a reset rolls it back)")?;
                }
                Ok(())
            }
        }
    }
}

/// Checks the first two words of a vector table at absolute address `table` of a program of
/// `program_len` bytes; `ram` is the RAM the application may put its stack in (the initial SP is
/// the stack's top, so `ram.end` itself is allowed).
pub fn check_vectors(
    table: u32,
    program_len: u32,
    words: [u32; 2],
    ram: &Range<u32>,
) -> Result<(u32, u32), VectorError> {
    let [sp, reset] = words;
    if !table.is_multiple_of(VECTOR_ALIGN) {
        return Err(VectorError::Misaligned { table });
    }
    if sp <= ram.start || sp > ram.end || !sp.is_multiple_of(8) {
        return Err(VectorError::StackPointer { table, sp });
    }
    let pc = reset & !1;
    let end = u64::from(table) + u64::from(program_len);
    if reset & 1 == 0 || pc < table || u64::from(pc) >= end {
        return Err(VectorError::ResetVector { table, reset });
    }
    Ok((sp, reset))
}

/// The bootloader's decision: runs [`update::boot`] over `flash` (which may install, roll back
/// or restore, power-cut safe) and checks the vector table of the image it leaves in *active*.
/// `flash_base` is the absolute address of the flash driver's offset 0 (0x0800_0000 on the
/// board), `ram` the RAM the application's stack may be in.
pub fn decide<F: NorFlash>(
    flash: &mut F,
    l: &UpdateLayout,
    flash_base: u32,
    ram: &Range<u32>,
) -> Result<Start, Refusal> {
    let boot = match update::boot(flash, l) {
        Ok(Some(b)) => b,
        Ok(None) => return Err(Refusal::NoImage),
        Err(e) => return Err(Refusal::Flash(e)),
    };
    let at = l.active.base + IMAGE_OFFSET;
    let mut w = [0u8; 8];
    flash.read(at, &mut w).map_err(|e| {
        Refusal::Flash(UpdateError::Flash {
            op: FlashOp::Read,
            offset: at,
            kind: embedded_storage::nor_flash::NorFlashError::kind(&e),
        })
    })?;
    let table = flash_base.wrapping_add(at);
    let words = [
        u32::from_le_bytes([w[0], w[1], w[2], w[3]]),
        u32::from_le_bytes([w[4], w[5], w[6], w[7]]),
    ];
    let (stack, reset) =
        check_vectors(table, boot.image.length, words, ram).map_err(|error| Refusal::Vectors {
            error,
            trial: boot.trial,
        })?;
    Ok(Start {
        boot,
        table,
        stack,
        reset,
    })
}

/// Address of the Cortex-M System Control Block's VTOR register.
pub const VTOR: u32 = 0xE000_ED08;

/// Starts the application of `s`: VTOR ← `s.table`, CONTROL ← 0 (MSP, privileged, no FP
/// context), MSP ← `s.stack`, branch to `s.reset`. Does not return.
///
/// # Safety
/// `s` must come from [`decide`] over the flash the CPU executes from (so the table and program
/// it names are a verified image at those addresses), and the caller must hold nothing that the
/// application's start-up would break (no interrupt enabled that the application does not
/// expect; the bootloader enables none).
#[cfg(all(target_arch = "arm", target_os = "none"))]
#[allow(unsafe_code)]
pub unsafe fn start(s: &Start) -> ! {
    // SAFETY: VTOR is the architecturally defined SCB register of every Armv7-M core; writing a
    // 512-byte aligned address of a valid vector table (checked by `decide`) is what it is for.
    // DSB + ISB make the new table visible before the branch.
    unsafe {
        core::ptr::write_volatile(VTOR as *mut u32, s.table);
        core::arch::asm!("dsb", "isb", options(nostack, preserves_flags));
    }
    // SAFETY: the application's reset handler expects a fresh stack at its initial SP and does
    // not return; this code's own stack is abandoned (nothing of it is used after the branch).
    // CONTROL = 0 selects MSP and clears FPCA, as after a reset.
    unsafe {
        core::arch::asm!(
            "msr CONTROL, {zero}",
            "isb",
            "msr MSP, {sp}",
            "bx {pc}",
            zero = in(reg) 0u32,
            sp = in(reg) s.stack,
            pc = in(reg) s.reset,
            options(noreturn, nomem, nostack),
        )
    }
}
