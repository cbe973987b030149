//! Flash layout of the STM32G474RE board — the one place these addresses are defined.
//!
//! The linker's view must agree: `memory.x` (the application) and `memory-bootloader.x` (the
//! bootloader) are static files that `firmware/tests/layout.rs` parses and checks against these
//! constants (every region's origin and length, no overlaps, page alignment). The board binaries
//! (`src/board/`, `src/bin/bootloader.rs`), the host's provisioning and update images (`modrob
//! record image`, `modrob firmware pack`) and the simulator's board-geometry modules all take the
//! layout from here.
//!
//! | what | address | size |
//! |---|---|---|
//! | flash (dual-bank mode: 2 KiB pages, 8-byte double-word programming) | 0x0800_0000 | 512 KiB |
//! | bootloader ([`BOOT_START`], `memory-bootloader.x`) | 0x0800_0000 | 32 KiB |
//! | *active* slot: [`crate::update::ImageHeader`], 0xFF padding, the application ([`APP_START`], `memory.x`) | 0x0800_8000 (program at 0x0800_8200) | 152 KiB |
//! | *dfu* slot (download) | 0x0802_E000 | 152 KiB |
//! | *backup* slot (rollback) | 0x0805_4000 | 152 KiB |
//! | update state log: two 2 KiB sectors | 0x0807_A000 | 4 KiB |
//! | unused | 0x0807_B000 | 4 KiB |
//! | record region: two [`RECORD_SLOT`] slots of [`crate::storage::RecordStore`] | 0x0807_C000 | 16 KiB |
//!
//! RAM: both binaries link SRAM1 + SRAM2 ([`RAM_START`], [`RAM_LEN`]); the 32 KiB CCM SRAM at
//! 0x1000_0000 is linked by neither, and its first bytes ([`RESUME_ADDR`]) carry the node-ID
//! across the warm reset of a program start (SRAM keeps its contents over a system reset).

use crate::app::FlashLayout;
use crate::update::{IMAGE_OFFSET, Region, UpdateLayout};

/// Address of the first flash byte (the MCU's flash base; offset 0 of the flash driver).
pub const FLASH_BASE: u32 = 0x0800_0000;
/// Flash size, bytes (STM32G474RE).
pub const FLASH_SIZE: u32 = 512 * 1024;
/// Flash page (erase unit) in dual-bank mode, bytes.
pub const FLASH_PAGE: u32 = 2048;
/// Flash programming unit (one double word), bytes.
pub const FLASH_WRITE: u32 = 8;

/// Absolute address of the bootloader (the reset vector table the MCU boots from).
pub const BOOT_START: u32 = FLASH_BASE;
/// Flash reserved for the bootloader, bytes.
pub const BOOT_LEN: u32 = 32 * 1024;

/// Bytes of each firmware slot (active, dfu, backup): header page + program.
pub const SLOT_LEN: u32 = 152 * 1024;
/// Absolute address of the *active* slot (its image header).
pub const ACTIVE_START: u32 = BOOT_START + BOOT_LEN;
/// Absolute address of the *dfu* (download) slot.
pub const DFU_START: u32 = ACTIVE_START + SLOT_LEN;
/// Absolute address of the *backup* slot.
pub const BACKUP_START: u32 = DFU_START + SLOT_LEN;
/// Absolute address of the update state log (two erase sectors).
pub const STATE_START: u32 = BACKUP_START + SLOT_LEN;
/// Size of the update state log, bytes.
pub const STATE_LEN: u32 = 2 * FLASH_PAGE;

/// Absolute address where the application is linked and runs: the *active* slot's program, after
/// the image header ([`IMAGE_OFFSET`] = 0x200, the alignment VTOR needs for the G474's 118-entry
/// vector table). Its vector table is the first thing there.
pub const APP_START: u32 = ACTIVE_START + IMAGE_OFFSET;
/// Largest application program, bytes (the slot less the header page).
pub const APP_LEN: u32 = SLOT_LEN - IMAGE_OFFSET;

/// Absolute address of the record region (the `RECORD` region of `memory.x`).
pub const RECORD_START: u32 = 0x0807_C000;
/// Size of the record region, bytes: two slots.
pub const RECORD_LEN: u32 = 16 * 1024;
/// Size of one record slot, bytes (four pages).
pub const RECORD_SLOT: u32 = RECORD_LEN / 2;
/// The record region's offset from [`FLASH_BASE`], as the flash driver addresses it.
pub const RECORD_OFFSET: u32 = RECORD_START - FLASH_BASE;

/// RAM both binaries link (SRAM1 80 KiB + SRAM2 16 KiB, contiguous), first byte.
pub const RAM_START: u32 = 0x2000_0000;
/// RAM both binaries link, bytes.
pub const RAM_LEN: u32 = 96 * 1024;
/// CCM SRAM word pair (linked by neither binary) that keeps the node-ID over a warm reset.
pub const RESUME_ADDR: u32 = 0x1000_0000;

/// Offset of an absolute flash address from [`FLASH_BASE`] (what the flash driver takes).
const fn off(addr: u32) -> u32 {
    addr - FLASH_BASE
}

/// The board's update slots (offsets from [`FLASH_BASE`]).
pub const BOARD_UPDATE_LAYOUT: UpdateLayout = UpdateLayout {
    active: Region {
        base: off(ACTIVE_START),
        len: SLOT_LEN,
    },
    dfu: Region {
        base: off(DFU_START),
        len: SLOT_LEN,
    },
    backup: Region {
        base: off(BACKUP_START),
        len: SLOT_LEN,
    },
    state: Region {
        base: off(STATE_START),
        len: STATE_LEN,
    },
};

/// The board's [`FlashLayout`] (offsets from [`FLASH_BASE`]). The 16 KiB region is all record
/// slots: there is no node configuration region, so LSS "store configuration" is refused. The
/// update slots are [`BOARD_UPDATE_LAYOUT`]: the bootloader (`src/bin/bootloader.rs`) runs the
/// boot decision and starts the application at [`APP_START`].
pub const BOARD_LAYOUT: FlashLayout = FlashLayout {
    record_base: RECORD_OFFSET,
    record_slot: RECORD_SLOT,
    config: None,
    update: Some(BOARD_UPDATE_LAYOUT),
};

// The geometry, checked when the firmware is compiled.
const _: () = {
    assert!(RECORD_START >= FLASH_BASE);
    assert!(RECORD_OFFSET + RECORD_LEN <= FLASH_SIZE);
    assert!(RECORD_OFFSET.is_multiple_of(FLASH_PAGE));
    assert!(RECORD_SLOT.is_multiple_of(FLASH_PAGE));
    assert!(RECORD_SLOT * 2 == RECORD_LEN);
    // Bootloader, slots, state log and record region in this order, page-aligned, inside the flash.
    assert!(BOOT_LEN.is_multiple_of(FLASH_PAGE) && SLOT_LEN.is_multiple_of(FLASH_PAGE));
    assert!(STATE_START + STATE_LEN <= RECORD_START);
    assert!(RECORD_START + RECORD_LEN <= FLASH_BASE + FLASH_SIZE);
    // VTOR: the vector table (118 words on the STM32G474, rounded up to 128) 512-byte aligned.
    assert!(APP_START.is_multiple_of(512));
    assert!(IMAGE_OFFSET as usize >= crate::update::HEADER_LEN);
};
