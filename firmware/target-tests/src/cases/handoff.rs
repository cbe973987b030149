//! The bootloader's decision (`firmware::handoff::decide` over `firmware::update::boot`) on a
//! RAM NOR-flash model of the board's geometry (2 KiB pages, 8-byte words): which image starts,
//! at which vector table, and that a damaged, half-written or unstartable image is not started.
//! The jump itself runs on the target only (`src/jump.rs`, after these cases).
//!
//! Layout of the 16 KiB model: active at 0, dfu at 4 KiB, backup at 8 KiB (4 KiB slots), the
//! state log at 12 KiB; the model's offset 0 stands for address 0x0800_0000, RAM is
//! 0x2000_0000..0x2001_8000 (the board's). Expected addresses are written out by hand.

use firmware::handoff::{Refusal, VectorError, decide};
use firmware::update::{
    self, BootOutcome, ImageHeader, Mark, Region, UpdateLayout, request_install, write_image,
};

use super::fakes::{Cut, RamFlash};

type Flash = RamFlash<16384>;

/// Three 4 KiB slots and the 4 KiB state log in a 16 KiB flash model (also the jump's layout).
pub const L: UpdateLayout = UpdateLayout {
    active: Region { base: 0, len: 4096 },
    dfu: Region {
        base: 4096,
        len: 4096,
    },
    backup: Region {
        base: 8192,
        len: 4096,
    },
    state: Region {
        base: 12288,
        len: 4096,
    },
};
const FLASH_BASE: u32 = 0x0800_0000;
const RAM: core::ops::Range<u32> = 0x2000_0000..0x2001_8000;

/// A 256-byte program for the active slot: vector table word 0 (initial SP) and word 1 (reset
/// vector), then `fill`.
fn program(sp: u32, reset: u32, fill: u8) -> [u8; 256] {
    let mut p = [fill; 256];
    p[0..4].copy_from_slice(&sp.to_le_bytes());
    p[4..8].copy_from_slice(&reset.to_le_bytes());
    p
}

fn header(id: u32, p: &[u8]) -> ImageHeader {
    ImageHeader::for_program(0xA1D, 1, id, p)
}

/// The program of a good image: stack at the top of RAM, reset handler at table + 0x40 (Thumb).
fn good(fill: u8) -> [u8; 256] {
    program(0x2001_8000, 0x0800_0241, fill)
}

fn with_image(slot: Region, id: u32, p: &[u8]) -> Flash {
    let mut f = Flash::new();
    write_image(&mut f, slot, &header(id, p), p).expect("write image");
    f
}

pub fn a_verified_image_starts_at_its_vector_table() {
    let p = good(0x11);
    let mut f = with_image(L.active, 0x0100_0000, &p);
    let s = decide(&mut f, &L, FLASH_BASE, &RAM).expect("a verified image starts");
    assert_eq!(
        s.table, 0x0800_0200,
        "vector table after the 512-byte header page"
    );
    assert_eq!(s.stack, 0x2001_8000);
    assert_eq!(s.reset, 0x0800_0241);
    assert_eq!(s.boot.image.software_id, 0x0100_0000);
    assert!(!s.boot.trial);
    assert_eq!(s.boot.outcome, BootOutcome::Normal);
    // The table of a slot at another base moves with it (a slot at 6 KiB: 0x0800_1A00).
    let mut l = L;
    l.active = Region {
        base: 6144,
        len: 2048,
    };
    l.dfu = Region {
        base: 4096,
        len: 2048,
    };
    l.backup = Region {
        base: 8192,
        len: 2048,
    };
    let p = program(0x2001_8000, 0x0800_1A41, 0x22);
    let mut f = with_image(l.active, 7, &p);
    let s = decide(&mut f, &l, FLASH_BASE, &RAM).expect("starts");
    assert_eq!((s.table, s.reset), (0x0800_1A00, 0x0800_1A41));
}

pub fn a_damaged_or_half_written_image_is_not_started() {
    let p = good(0x33);
    // Blank flash: nothing to start.
    assert_eq!(
        decide(&mut Flash::new(), &L, FLASH_BASE, &RAM),
        Err(Refusal::NoImage)
    );
    // One program byte flipped (header intact), no backup.
    let mut f = with_image(L.active, 1, &p);
    f.bytes_mut()[0x200 + 100] ^= 0x04;
    assert_eq!(decide(&mut f, &L, FLASH_BASE, &RAM), Err(Refusal::NoImage));
    // The same with a valid backup: restored from it, and that one starts.
    let mut f = with_image(L.backup, 0x0100_0000, &good(0x44));
    write_image(&mut f, L.active, &header(2, &p), &p).expect("write");
    f.bytes_mut()[0x200 + 100] ^= 0x04;
    let s = decide(&mut f, &L, FLASH_BASE, &RAM).expect("restored backup starts");
    assert_eq!(s.boot.image.software_id, 0x0100_0000);
    assert_eq!(s.boot.outcome, BootOutcome::Restored);
    assert_eq!(s.table, 0x0800_0200);
    // Power cut at every flash operation of writing the image (clean and garbage): until the
    // last operation the slot never starts.
    let total = {
        let mut f = Flash::new();
        write_image(&mut f, L.active, &header(3, &p), &p).expect("write");
        f.ops()
    };
    assert!(total > 30, "{total} operations");
    for cut in [Cut::Clean, Cut::Garbage(0x5EED)] {
        for n in 0..total {
            let mut f = Flash::new();
            f.cut_after(n, cut);
            assert!(write_image(&mut f, L.active, &header(3, &p), &p).is_err());
            f.power_on();
            assert_eq!(
                decide(&mut f, &L, FLASH_BASE, &RAM),
                Err(Refusal::NoImage),
                "cut after {n} of {total} operations ({cut:?})"
            );
        }
    }
}

pub fn a_vector_table_that_cannot_start_is_refused() {
    let t = 0x0800_0200;
    let cases = [
        // SP outside RAM (CCM SRAM, flash), at its bottom, or not 8-byte aligned.
        (
            program(0x1000_8000, 0x0800_0241, 0),
            VectorError::StackPointer {
                table: t,
                sp: 0x1000_8000,
            },
        ),
        (
            program(0x2000_0000, 0x0800_0241, 0),
            VectorError::StackPointer {
                table: t,
                sp: 0x2000_0000,
            },
        ),
        (
            program(0x2001_8008, 0x0800_0241, 0),
            VectorError::StackPointer {
                table: t,
                sp: 0x2001_8008,
            },
        ),
        (
            program(0x2001_7FFC, 0x0800_0241, 0),
            VectorError::StackPointer {
                table: t,
                sp: 0x2001_7FFC,
            },
        ),
        // Reset vector without the Thumb bit, before the table, at or past the program's end
        // (0x0800_0200 + 256 = 0x0800_0300), erased.
        (
            program(0x2001_8000, 0x0800_0240, 0),
            VectorError::ResetVector {
                table: t,
                reset: 0x0800_0240,
            },
        ),
        (
            program(0x2001_8000, 0x0800_01F1, 0),
            VectorError::ResetVector {
                table: t,
                reset: 0x0800_01F1,
            },
        ),
        (
            program(0x2001_8000, 0x0800_0301, 0),
            VectorError::ResetVector {
                table: t,
                reset: 0x0800_0301,
            },
        ),
        (
            program(0x2001_8000, 0xFFFF_FFFF, 0),
            VectorError::ResetVector {
                table: t,
                reset: 0xFFFF_FFFF,
            },
        ),
    ];
    for (p, want) in cases {
        let mut f = with_image(L.active, 1, &p);
        assert_eq!(
            decide(&mut f, &L, FLASH_BASE, &RAM),
            Err(Refusal::Vectors {
                error: want,
                trial: false
            })
        );
    }
    // The last byte of the program is still inside it.
    let mut f = with_image(L.active, 1, &program(0x2001_8000, 0x0800_02FF, 0));
    assert_eq!(
        decide(&mut f, &L, FLASH_BASE, &RAM).map(|s| s.reset),
        Ok(0x0800_02FF)
    );
    // A table that is not 512-byte aligned (a flash base off by 0x100).
    let mut f = with_image(L.active, 1, &good(0));
    assert_eq!(
        decide(&mut f, &L, 0x0800_0100, &RAM),
        Err(Refusal::Vectors {
            error: VectorError::Misaligned { table: 0x0800_0300 },
            trial: false
        })
    );
    // A new image with a good CRC but a bad vector table, installed: refused on trial, and the
    // reset the bootloader then does rolls the old image back.
    let old = good(0x55);
    let new = program(0x2001_8000, 0x0800_0240, 0x66);
    let mut f = with_image(L.active, 0x0100_0000, &old);
    write_image(&mut f, L.dfu, &header(0x0101_0000, &new), &new).expect("write dfu");
    assert!(request_install(&mut f, &L).expect("flash").is_ok());
    assert_eq!(
        decide(&mut f, &L, FLASH_BASE, &RAM),
        Err(Refusal::Vectors {
            error: VectorError::ResetVector {
                table: t,
                reset: 0x0800_0240
            },
            trial: true
        })
    );
    assert_eq!(
        update::read_log(&mut f, &L).expect("log").last,
        Some(Mark::Trial)
    );
    let s = decide(&mut f, &L, FLASH_BASE, &RAM).expect("rolled back");
    assert_eq!(s.boot.image.software_id, 0x0100_0000);
    assert_eq!(s.boot.outcome, BootOutcome::RolledBack);
    assert_eq!(s.reset, 0x0800_0241);
}
