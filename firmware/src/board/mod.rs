use defmt_rtt as _;
use panic_probe as _;
use embassy_time as _;
use embassy_futures as _;

#[cortex_m_rt::entry]
fn main() -> ! {
    let _p = embassy_stm32::init(Default::default());
    defmt::info!("boot");
    loop {
        cortex_m::asm::wfi();
    }
}
