//! Flash layout of the STM32G474RE board — the one place these addresses are defined.
//!
//! `memory.x` (the linker's view) must agree: `firmware/tests/layout.rs` parses it and checks its
//! `RECORD` region against [`RECORD_START`] and [`RECORD_LEN`], and that no other region overlaps
//! it. The board binary (`src/board/`), the host's provisioning images (`modrob record image`)
//! and the simulator's board-geometry modules all take the layout from here.
//!
//! | what | address | size |
//! |---|---|---|
//! | flash (dual-bank mode: 2 KiB pages, 8-byte double-word programming) | 0x0800_0000 | 512 KiB |
//! | record region: two [`RECORD_SLOT`] slots of [`crate::storage::RecordStore`] | 0x0807_C000 | 16 KiB |

use crate::app::FlashLayout;

/// Address of the first flash byte (the MCU's flash base; offset 0 of the flash driver).
pub const FLASH_BASE: u32 = 0x0800_0000;
/// Flash size, bytes (STM32G474RE).
pub const FLASH_SIZE: u32 = 512 * 1024;
/// Flash page (erase unit) in dual-bank mode, bytes.
pub const FLASH_PAGE: u32 = 2048;
/// Flash programming unit (one double word), bytes.
pub const FLASH_WRITE: u32 = 8;

/// Absolute address of the record region (the `RECORD` region of `memory.x`).
pub const RECORD_START: u32 = 0x0807_C000;
/// Size of the record region, bytes: two slots.
pub const RECORD_LEN: u32 = 16 * 1024;
/// Size of one record slot, bytes (four pages).
pub const RECORD_SLOT: u32 = RECORD_LEN / 2;
/// The record region's offset from [`FLASH_BASE`], as the flash driver addresses it.
pub const RECORD_OFFSET: u32 = RECORD_START - FLASH_BASE;

/// The board's [`FlashLayout`] (offsets from [`FLASH_BASE`]). The 16 KiB region is all record
/// slots: there is no node configuration region, so LSS "store configuration" is refused. No
/// bootloader on the board yet (the program is linked at 0x0800_0000, not behind an update
/// header), so there are no update slots: a program download (0x1F50) is refused with
/// 0x0601_0000.
pub const BOARD_LAYOUT: FlashLayout = FlashLayout {
    record_base: RECORD_OFFSET,
    record_slot: RECORD_SLOT,
    config: None,
    update: None,
};

// The geometry the record store needs, checked when the firmware is compiled.
const _: () = {
    assert!(RECORD_START >= FLASH_BASE);
    assert!(RECORD_OFFSET + RECORD_LEN <= FLASH_SIZE);
    assert!(RECORD_OFFSET.is_multiple_of(FLASH_PAGE));
    assert!(RECORD_SLOT.is_multiple_of(FLASH_PAGE));
    assert!(RECORD_SLOT * 2 == RECORD_LEN);
};
