//! Stack high-water marks by stack painting.
//!
//! [`Window::paint_below_here`] fills the free stack below the caller (from `GAP` bytes under the
//! current stack pointer down to the stack's end, `_stack_end` of cortex-m-rt) with a pattern;
//! [`Window::used`] then finds the lowest word that no longer holds it: everything the code ran
//! since used at most down to there. A frame that reserved stack but never wrote its lowest words
//! is under-counted by those words (the usual limit of painting); the `GAP` bytes right under the
//! caller are never painted, so a figure below `GAP` reads as `GAP`.
//!
//! [`measure`] does this around one call on the module's paths (`Module::new`, `Module::poll`) and
//! keeps the deepest figure per path for [`report`].

use core::sync::atomic::{AtomicU32, Ordering};

use crate::cases::Path;
use crate::out;

const PAINT: u32 = 0xC0DE_5AFE;
/// Left unpainted under the stack pointer: room for the painting function's own frame.
const GAP: u32 = 256;

unsafe extern "C" {
    /// Lowest address of the stack region (cortex-m-rt's link.x: the end of .bss, 4-aligned).
    static _stack_end: u32;
}

fn stack_end() -> u32 {
    // Only the address of the linker symbol is taken; it is never read.
    (&raw const _stack_end) as u32
}

/// A painted stack window: `[lo, top)`, where `top` is the stack pointer when it was painted.
pub struct Window {
    lo: u32,
    top: u32,
}

impl Window {
    /// Paints the stack below the caller's stack pointer (minus `GAP`).
    #[inline(always)]
    pub fn paint_below_here() -> Window {
        let top = cortex_m::register::msp::read();
        let lo = stack_end();
        paint(lo, top - GAP);
        Window { lo, top }
    }

    /// Bytes of stack used below `top` since the window was painted.
    #[inline(always)]
    pub fn used(&self) -> u32 {
        let mut a = self.lo;
        while a < self.top - GAP {
            // SAFETY: `a` is a 4-aligned address in the stack region [_stack_end, top) of RAM, so
            // it is valid for a volatile read of a u32; nothing holds a Rust reference to it.
            if unsafe { core::ptr::read_volatile(a as *const u32) } != PAINT {
                break;
            }
            a += 4;
        }
        self.top - a
    }
}

#[inline(never)]
fn paint(lo: u32, hi: u32) {
    let mut a = lo;
    while a < hi {
        // SAFETY: [lo, hi) lies in the stack region below the live stack (hi is `GAP` bytes under
        // the caller's stack pointer, and this leaf function's frame fits in `GAP`): no live
        // object is there, the memory is RAM, and the address is 4-aligned (lo is, by link.x).
        unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
}

static DEEPEST: [AtomicU32; Path::COUNT] = [const { AtomicU32::new(0) }; Path::COUNT];
static CALLS: [AtomicU32; Path::COUNT] = [const { AtomicU32::new(0) }; Path::COUNT];

/// Runs `f` (one call of the module's `path`) with the stack below painted; keeps the deepest use.
#[inline(always)]
pub fn measure<R>(path: Path, f: impl FnOnce() -> R) -> R {
    let w = Window::paint_below_here();
    let r = f();
    let used = w.used();
    DEEPEST[path as usize].fetch_max(used, Ordering::Relaxed);
    CALLS[path as usize].fetch_add(1, Ordering::Relaxed);
    r
}

/// Prints the figures (semihosting stdout).
pub fn report(whole_run: u32) {
    out!(
        "stack: region {} B (RAM end - .bss end); deepest case incl. its fakes: {} B",
        cortex_m_rt_stack_start() - stack_end(),
        whole_run
    );
    for p in Path::ALL {
        out!(
            "stack: {}: {} B deepest over {} calls",
            p.name(),
            DEEPEST[*p as usize].load(Ordering::Relaxed),
            CALLS[*p as usize].load(Ordering::Relaxed)
        );
    }
}

unsafe extern "C" {
    /// Initial stack pointer (top of RAM), cortex-m-rt's link.x.
    static _stack_start: u32;
}

fn cortex_m_rt_stack_start() -> u32 {
    // Only the address of the linker symbol is taken; it is never read.
    (&raw const _stack_start) as u32
}
