//! STM32G474RE board support (NUCLEO-G474RE pinout; the same MCU as e.g. the moteus r4 servo
//! drive). Device-only: compiled for `target_os = "none"`.
//!
//! Pins: FDCAN1 RX = PA11, TX = PA12 (classic CAN, 1 Mbit/s, to an external transceiver);
//! chain enable input = PB0 (pull-down), chain enable output = PB1 (push-pull, starts low).
//! Record region: the last 16 KiB of flash (see `memory.x`), two 8 KiB slots.

mod can;

use defmt_rtt as _;
use panic_probe as _;

use embassy_stm32::flash::Flash;
use embassy_stm32::gpio::{Input, Level, Output, Pull, Speed};
use embassy_stm32::{bind_interrupts, can as fdcan, peripherals};
use embedded_can::nb::Can as _;
use firmware::boot::{RecordStatus, load_record};
use firmware::storage::RecordStore;
use protocol::record::MAX_ENCODED_LEN;
use protocol::time::Instant;

bind_interrupts!(struct Irqs {
    FDCAN1_IT0 => fdcan::IT0InterruptHandler<peripherals::FDCAN1>;
    FDCAN1_IT1 => fdcan::IT1InterruptHandler<peripherals::FDCAN1>;
});

/// Record region, offset from the flash base (0x0807C000 − 0x08000000), and slot size, bytes.
const RECORD_OFFSET: u32 = 0x7_C000;
const RECORD_SLOT: u32 = 8 * 1024;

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
    let mut can = can::BoardCan::new(cfg.into_normal_mode());
    let chain_in = Input::new(p.PB0, Pull::Down);
    let _chain_out = Output::new(p.PB1, Level::Low, Speed::Low);
    let flash = Flash::new_blocking(p.FLASH);

    // Boot: load, decode and validate the stored record. A module without a valid record still
    // runs (it must answer SDO and report the problem), but never enables torque.
    let mut record = [0u8; MAX_ENCODED_LEN];
    let (status, record_len) = match RecordStore::new(flash, RECORD_OFFSET, RECORD_SLOT) {
        Ok(mut store) => load_record(&mut store, &mut record),
        Err(e) => (RecordStatus::Unreadable(e), 0),
    };
    match &status {
        RecordStatus::Valid(r) => defmt::info!(
            "record: serial {=u32}, {=usize} bytes",
            r.identity.serial,
            record_len
        ),
        RecordStatus::Missing => defmt::warn!("no record stored: torque disabled"),
        RecordStatus::Unreadable(_) => defmt::error!("record storage unreadable: torque disabled"),
        RecordStatus::Undecodable(_) => {
            defmt::error!("stored record does not decode: torque disabled")
        }
        RecordStatus::Invalid(e) => defmt::error!(
            "stored record invalid (field {=str}): torque disabled",
            e.field
        ),
    }
    let drive_limits = status.drive_limits();

    let mut rx_frames: u32 = 0;
    loop {
        let t = now();
        // INTEGRATION POINT (CANopen node, next step): build the node (NMT, LSS over
        // chain_in/_chain_out, SDO server with `record[..record_len]` at 0x2000, heartbeat, PDOs,
        // CiA 402) and, on a joint module, a `firmware::drive::Drive::new(actuator, encoder,
        // drive_limits, deadline)` over the board's actuator/encoder (none on this board yet);
        // then hand every frame received here to the node and poll node and drive with `t`.
        // The loop busy-polls (no WFE) so the watchdog runs every iteration.
        while let Ok(frame) = can.receive() {
            rx_frames = rx_frames.wrapping_add(1);
            defmt::trace!("rx {:x} len {}", frame.raw_id(), frame.payload().len());
        }
        let enabled = chain_in.is_high();
        defmt::trace!(
            "t = {} us, chain in = {}, record = {} bytes, torque allowed = {}, rx = {}",
            t.as_micros(),
            enabled,
            record_len,
            drive_limits.is_some(),
            rx_frames
        );
    }
}
