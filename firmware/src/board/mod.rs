//! STM32G474RE board support (NUCLEO-G474RE pinout; the same MCU as e.g. the moteus r4 servo
//! drive). Device-only: compiled for `target_os = "none"`.
//!
//! Pins: FDCAN1 RX = PA11, TX = PA12 (classic CAN, 1 Mbit/s, to an external transceiver);
//! chain enable input = PB0 (pull-down), chain enable output = PB1 (push-pull, starts low).
//! Record region: the last 16 KiB of flash (`firmware::layout`, agreeing with `memory.x`), two
//! 8 KiB slots. The application runs from the *active* update slot, started by the bootloader
//! (`src/bin/bootloader.rs`); a program start (0x1F51) resets the MCU into it, keeping the
//! node-ID ([`resume`]).

mod can;
mod resume;

use defmt_rtt as _;
use panic_probe as _;

use embassy_stm32::flash::Flash;
use embassy_stm32::gpio::{Input, Level, Output, Pull, Speed};
use embassy_stm32::{bind_interrupts, can as fdcan, peripherals};
use firmware::app::{Module, ModuleConfig, NoJoint};
use protocol::record::Identity;
use protocol::time::Instant;

bind_interrupts!(struct Irqs {
    FDCAN1_IT0 => fdcan::IT0InterruptHandler<peripherals::FDCAN1>;
    FDCAN1_IT1 => fdcan::IT1InterruptHandler<peripherals::FDCAN1>;
});

/// Vendor-ID of the factory identity (modrob's, as in the characterization files).
const FACTORY_VENDOR: u32 = 0xA1D;

/// CAN bit rate, bit/s.
const BITRATE: u32 = 1_000_000;

fn now() -> Instant {
    Instant::from_micros(embassy_time::Instant::now().as_micros())
}

#[cortex_m_rt::entry]
fn main() -> ! {
    let p = embassy_stm32::init(Default::default());
    defmt::info!("modrob module firmware {}", env!("CARGO_PKG_VERSION"));

    // Peripherals → hal trait implementations.
    let mut cfg = fdcan::CanConfigurator::new(p.FDCAN1, p.PA11, p.PA12, Irqs);
    cfg.set_bitrate(BITRATE);
    let can = can::BoardCan::new(cfg.into_normal_mode());
    let chain_in = Input::new(p.PB0, Pull::Down);
    let chain_out = Output::new(p.PB1, Level::Low, Speed::Low);
    let flash = Flash::new_blocking(p.FLASH);

    // The factory identity (LSS address and 0x1018 while no valid record is stored): the MCU's
    // 96-bit unique ID folded into the serial number.
    let uid = embassy_stm32::uid::uid();
    let mut serial = 0u32;
    for c in uid.chunks(4) {
        let mut w = [0u8; 4];
        w[..c.len()].copy_from_slice(c);
        serial ^= u32::from_le_bytes(w);
    }
    let factory = Identity {
        vendor_id: FACTORY_VENDOR,
        product_code: 0,
        revision: 0,
        serial,
    };
    // Flash layout: `firmware::layout` (the 16 KiB record region is all record slots: LSS "store
    // configuration" is refused; update slots for 0x1F50, installed by the bootloader).
    let layout = firmware::layout::BOARD_LAYOUT;
    let mut config = ModuleConfig::new(layout, factory);
    config.resume_node_id = resume::take();
    if !resume::survives_reset() {
        defmt::warn!("option bit CCMSRAM_RST = 0: the node-ID is lost at a program start (0x1F51)");
    }
    // Boot: the application loads, decodes and validates the stored record. A module without a
    // valid record still runs (answers SDO, reports the problem) but never enables torque. This
    // board has no power stage yet: it runs as a module without joint hardware.
    let mut module: Module<_, _, _, _, NoJoint, NoJoint> =
        Module::new(can, chain_in, chain_out, flash, None, config, now());
    defmt::info!(
        "record status {=u32:#x}, {=usize} record bytes",
        module.status(),
        module.record_bytes().len()
    );

    // The loop busy-polls (no WFE) so the drive watchdog and the heartbeat run every iteration.
    // A program start or reset (0x1F51) answered on the wire: reset into the bootloader (which
    // installs a downloaded image), keeping the node-ID.
    loop {
        let _next_wakeup = module.poll(now());
        if module.reset_requested() {
            if let Some(n) = module.node_id() {
                resume::store(n);
            }
            cortex_m::peripheral::SCB::sys_reset();
        }
    }
}
