//! The protocol and firmware-logic tests on the target ISA: `thumbv7em-none-eabihf` (Cortex-M4F,
//! hard float) under `qemu-system-arm -machine mps2-an386`, with semihosting for output and the
//! exit status.
//!
//! The test bodies are `src/cases/`, shared with the host (`firmware/tests/target_cases.rs` runs
//! the same module under `cargo test`). Here every case runs in turn; a failing assertion panics,
//! the panic handler prints the message and exits QEMU with status 1; a HardFault does the same.
//! After the cases the harness prints the stack high-water marks it measured by stack painting
//! (see [`probe`]), then runs the bootloader's jump into a test image ([`jump`]), which exits 0.
#![no_std]
#![no_main]

mod cases;
mod jump;
mod probe;

use cortex_m_rt::{ExceptionFrame, entry, exception};
use cortex_m_semihosting::debug;

/// Writes to the host's stdout (semihosting); output errors are ignored (nothing to report them to).
macro_rules! out {
    ($($arg:tt)*) => {{
        if let Ok(mut o) = ::cortex_m_semihosting::hio::hstdout() {
            let _ = ::core::fmt::Write::write_fmt(&mut o, format_args!("{}\n", format_args!($($arg)*)));
        }
    }};
}
pub(crate) use out;

#[entry]
fn main() -> ! {
    out!(
        "modrob target tests: {} cases on {} (qemu mps2-an386)",
        cases::ALL.len(),
        env!("TARGET_TRIPLE")
    );
    let mut deepest = 0;
    for (name, case) in cases::ALL {
        let w = probe::Window::paint_below_here();
        case();
        let used = w.used();
        deepest = deepest.max(used);
        out!("case {name} ... ok (stack {used} B)");
    }
    out!("all {} cases passed", cases::ALL.len());
    probe::report(deepest);
    out!(
        "sizes: Module struct: link module (as the board runs) {} B, joint module {} B",
        core::mem::size_of::<cases::module::LinkModule<'static>>(),
        core::mem::size_of::<cases::module::JointModule<'static>>()
    );
    // The last step: it does not come back (the test image exits); a return is a failure.
    jump::run();
    out!("FAILED: the bootloader code returned instead of starting the test image");
    debug::exit(debug::EXIT_FAILURE);
    // `exit` returns only if semihosting is off (not under QEMU with semihosting enabled).
    loop {
        cortex_m::asm::bkpt();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    out!("FAILED: {info}");
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::bkpt();
    }
}

#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    out!("FAILED: HardFault at pc {:#010x}", ef.pc());
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::bkpt();
    }
}
