//! modrob board bootloader (STM32G474RE): linked at 0x0800_0000 (`memory-bootloader.x`), the
//! reset vector table the MCU boots from.
//!
//! At every reset it runs the boot decision over the board's flash driver
//! ([`firmware::handoff::decide`] → [`firmware::update::boot`]: a pending install is copied in,
//! a trial image that did not confirm is rolled back, a damaged *active* slot is restored from
//! *backup* — each step power-cut safe), then starts the application in the *active* slot
//! ([`firmware::layout::APP_START`], 0x0800_8200) with VTOR set to its vector table. Without a
//! valid image it stays here (a defmt error, then `wfi` forever): nothing runs that could enable
//! torque. A just installed image whose vector table cannot start (it passed its CRC but was not
//! linked for the active slot) is rolled back by a reset. It does not link the CANopen stack: only `update`, `handoff` and the flash driver.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(all(target_os = "none", feature = "board"))]
mod board {
    use defmt_rtt as _;
    use panic_probe as _;

    use embassy_stm32::flash::Flash;
    use firmware::handoff::{self, Refusal, VectorError};
    use firmware::layout::{BOARD_UPDATE_LAYOUT, FLASH_BASE, RAM_LEN, RAM_START};

    /// Boot decisions tried before giving up on flash errors (each continues where the last one
    /// stopped).
    const ATTEMPTS: u32 = 3;

    #[cortex_m_rt::entry]
    fn main() -> ! {
        // SAFETY: nothing else runs (no interrupt is enabled, the application has not started),
        // so taking the FLASH peripheral without `embassy_stm32::init` aliases nothing; the
        // blocking flash driver needs no clock set-up (the flash interface runs on HCLK at reset).
        let p = unsafe { embassy_stm32::Peripherals::steal() };
        let mut flash = Flash::new_blocking(p.FLASH);
        let ram = RAM_START..RAM_START + RAM_LEN;
        for attempt in 1..=ATTEMPTS {
            match handoff::decide(&mut flash, &BOARD_UPDATE_LAYOUT, FLASH_BASE, &ram) {
                Ok(s) => {
                    defmt::info!(
                        "starting image {=u32:#x} (trial: {=bool}) at {=u32:#x}",
                        s.boot.image.software_id,
                        s.boot.trial,
                        s.table
                    );
                    // SAFETY: `s` comes from `decide` over the flash this CPU executes from: a
                    // verified image (header and program CRC-32) whose vector table is aligned
                    // and whose SP and reset vector are checked; no interrupt is enabled.
                    unsafe { handoff::start(&s) }
                }
                Err(Refusal::Flash(e)) => {
                    defmt::error!(
                        "boot decision failed (attempt {=u32} of {=u32}): {}",
                        attempt,
                        ATTEMPTS,
                        defmt::Display2Format(&e)
                    );
                }
                Err(Refusal::NoImage) => {
                    defmt::error!("no valid firmware image in the active or backup slot");
                    break;
                }
                Err(Refusal::Vectors { error, trial }) => {
                    let (what, table, word) = match error {
                        VectorError::Misaligned { table } => ("misaligned table", table, table),
                        VectorError::StackPointer { table, sp } => ("stack pointer", table, sp),
                        VectorError::ResetVector { table, reset } => ("reset vector", table, reset),
                    };
                    defmt::error!(
                        "image not started: {=str} {=u32:#x} (vector table {=u32:#x})",
                        what,
                        word,
                        table
                    );
                    if trial {
                        // A just installed image: the reset finds it unconfirmed and rolls back.
                        defmt::error!("the new image cannot start: resetting to roll back");
                        cortex_m::peripheral::SCB::sys_reset();
                    }
                    break;
                }
            }
        }
        defmt::error!("staying in the bootloader: flash a firmware image");
        loop {
            cortex_m::asm::wfi();
        }
    }
}

#[cfg(not(target_os = "none"))]
fn main() {
    eprintln!("the modrob bootloader runs on thumbv7em-none-eabihf (STM32G474RE)");
}
