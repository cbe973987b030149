//! The bootloader's jump, for real, on the target: `firmware::handoff::decide` chooses a test
//! image placed in a slot of a flash model in this machine's RAM (which the Cortex-M4 executes
//! from), and `firmware::handoff::start` starts it. The image's reset handler (a four-byte
//! trampoline inside the image, so the reset vector is inside the program as the bootloader
//! requires) branches to [`test_app`], which checks VTOR and MSP and reports over semihosting.
//!
//! Before that, the same slot with one program byte flipped must not be started (`decide`
//! refuses, nothing jumps). Runs after every case, as the last step of the harness: the jump
//! abandons the harness's stack, and [`test_app`] ends the run (exit 0 only if both checks hold).

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m_semihosting::debug;
use embedded_storage::nor_flash::{ErrorType, NorFlash, NorFlashErrorKind, ReadNorFlash};
use firmware::handoff::{self, Refusal, VTOR};
use firmware::update::{self, ImageHeader, UpdateLayout, write_image};

use crate::out;

/// Bytes of the model: three 4 KiB slots and the 4 KiB state log.
const LEN: usize = 16384;
/// The handoff cases' layout.
const LAYOUT: UpdateLayout = crate::cases::handoff::L;

/// The flash model's bytes (a `cortex_m::singleton!` static), page-aligned so the active
/// slot's vector table (offset 0x200) is 512-byte aligned as VTOR requires.
#[repr(C, align(2048))]
struct Pages([u8; LEN]);

/// The test application's stack (its initial SP is the top).
#[repr(C, align(8))]
struct Stack([u8; 8192]);
static mut APP_STACK: Stack = Stack([0; 8192]);

/// What [`test_app`] must find: the vector table's address and the initial SP.
static WANT_VTOR: AtomicU32 = AtomicU32::new(0);
static WANT_SP: AtomicU32 = AtomicU32::new(0);

/// NOR flash (2 KiB pages, 8-byte words: erase sets 0xFF, programming clears bits) over
/// [`Pages`], at a real address.
struct MemFlash(&'static mut [u8; LEN]);

#[derive(Debug)]
struct Bounds;
impl embedded_storage::nor_flash::NorFlashError for Bounds {
    fn kind(&self) -> NorFlashErrorKind {
        NorFlashErrorKind::OutOfBounds
    }
}
impl ErrorType for MemFlash {
    type Error = Bounds;
}
impl ReadNorFlash for MemFlash {
    const READ_SIZE: usize = 1;
    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), Bounds> {
        let o = offset as usize;
        let src = self.0.get(o..o + bytes.len()).ok_or(Bounds)?;
        bytes.copy_from_slice(src);
        Ok(())
    }
    fn capacity(&self) -> usize {
        LEN
    }
}
impl NorFlash for MemFlash {
    const WRITE_SIZE: usize = 8;
    const ERASE_SIZE: usize = 2048;
    fn erase(&mut self, from: u32, to: u32) -> Result<(), Bounds> {
        self.0
            .get_mut(from as usize..to as usize)
            .ok_or(Bounds)?
            .fill(0xFF);
        Ok(())
    }
    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), Bounds> {
        let o = offset as usize;
        let dst = self.0.get_mut(o..o + bytes.len()).ok_or(Bounds)?;
        for (d, s) in dst.iter_mut().zip(bytes) {
            *d &= s;
        }
        Ok(())
    }
}

unsafe extern "C" {
    /// cortex-m-rt's exception vectors (NMI … SysTick, 14 words after SP and Reset).
    static __EXCEPTIONS: [u32; 14];
}

/// The test program: a 16-word vector table (SP, reset = the trampoline at +0x40, then the
/// harness's own exception handlers so a fault after the jump is still reported), then the
/// trampoline `ldr r0, [pc, #0]; bx r0; .word test_app`.
fn program(table: u32, sp: u32) -> [u8; 72] {
    let mut p = [0u8; 72];
    let mut put = |i: usize, w: u32| p[4 * i..4 * i + 4].copy_from_slice(&w.to_le_bytes());
    put(0, sp);
    put(1, (table + 0x40) | 1);
    // SAFETY: a linker-defined array of 14 words in .vector_table (flash), only read.
    let exceptions = unsafe { core::ptr::read_volatile(&raw const __EXCEPTIONS) };
    for (i, w) in exceptions.into_iter().enumerate() {
        put(2 + i, w);
    }
    // At +0x40: `ldr r0, [pc, #0]` (0x4800; PC = +0x44) and `bx r0` (0x4700), little-endian.
    put(16, 0x4700_4800);
    put(17, test_app as *const () as u32 | 1);
    p
}

/// Runs the two checks; returns only if the bootloader code did not jump (a failure).
pub fn run() {
    let Some(pages) = cortex_m::singleton!(: Pages = Pages([0xFF; LEN])) else {
        panic!("jump::run runs once");
    };
    let mem = &mut pages.0;
    // Only the address of the stack is taken (the test image's initial SP).
    let stack_top = (&raw const APP_STACK) as u32 + 8192;
    let base = mem.as_ptr() as u32;
    let table = base + LAYOUT.active.base + firmware::update::IMAGE_OFFSET;
    let p = program(table, stack_top);
    let h = ImageHeader::for_program(0xA1D, 1, 0x0102_0003, &p);
    let mut flash = MemFlash(mem);
    write_image(&mut flash, LAYOUT.active, &h, &p).expect("write the test image");
    let ram = 0x2000_0000..0x2040_0000;

    // A damaged slot (one program byte flipped under a good header): not started.
    flash.0[0x200 + 0x41] ^= 0x01;
    let r = handoff::decide(&mut flash, &LAYOUT, base, &ram);
    assert_eq!(
        r,
        Err(Refusal::NoImage),
        "a slot with a bad CRC must not start"
    );
    out!("jump: a slot with a bad program CRC is not started");

    // The good path, and the bootloader's deepest one: an install. The active slot holds the
    // same program as version 0x0102_0002, the dfu slot the test image (0x0102_0003), the log
    // says INSTALL; the decision copies active → backup and dfu → active, then starts it on
    // trial. Its stack is measured by painting (the flash model is a static here, not on the
    // stack, as the board's flash is not).
    flash.0.fill(0xFF);
    let old = ImageHeader::for_program(0xA1D, 1, 0x0102_0002, &p);
    write_image(&mut flash, LAYOUT.active, &old, &p).expect("write the old image");
    write_image(&mut flash, LAYOUT.dfu, &h, &p).expect("write the new image");
    let req = update::request_install(&mut flash, &LAYOUT).expect("flash");
    assert_eq!(req, Ok(h));
    let w = crate::probe::Window::paint_below_here();
    let s = handoff::decide(&mut flash, &LAYOUT, base, &ram).expect("the new image starts");
    out!(
        "stack: handoff::decide (the bootloader's path: install copies, marks, vector check): {} B",
        w.used()
    );
    assert_eq!(
        (s.boot.image.software_id, s.boot.trial),
        (0x0102_0003, true)
    );
    assert_eq!((s.table, s.stack), (table, stack_top));
    WANT_VTOR.store(table, Ordering::SeqCst);
    WANT_SP.store(stack_top, Ordering::SeqCst);
    out!("jump: starting the test image, vector table {table:#010x}, SP {stack_top:#010x}");
    // SAFETY: `s` comes from `decide` over memory this CPU executes from (RAM of mps2-an386);
    // the image's table holds the harness's own exception handlers and its reset handler jumps
    // to `test_app`; no interrupt is enabled.
    unsafe { handoff::start(&s) }
}

/// The started "application": VTOR must be its vector table and MSP near its initial SP.
extern "C" fn test_app() -> ! {
    // SAFETY: VTOR is the SCB register at 0xE000_ED08, always readable in privileged mode.
    let vtor = unsafe { core::ptr::read_volatile(VTOR as *const u32) };
    let sp = cortex_m::register::msp::read();
    let (want_vtor, want_sp) = (
        WANT_VTOR.load(Ordering::SeqCst),
        WANT_SP.load(Ordering::SeqCst),
    );
    let sp_ok = sp <= want_sp && want_sp - sp < 1024;
    if vtor == want_vtor && sp_ok {
        out!(
            "jump: the test image runs with VTOR = {vtor:#010x} (its table), MSP = {sp:#010x} ... ok"
        );
        debug::exit(debug::EXIT_SUCCESS);
    } else {
        out!(
            "FAILED: after the jump VTOR = {vtor:#010x} (want {want_vtor:#010x}), MSP = {sp:#010x} (want just below {want_sp:#010x})"
        );
        debug::exit(debug::EXIT_FAILURE);
    }
    loop {
        cortex_m::asm::bkpt();
    }
}
