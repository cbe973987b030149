//! Timed faults of a simulated assembly (`SimAssembly::schedule`: module reboots, chain lines
//! stuck at a time, flash power cuts that take the module's supply with them) and host stalls.

#[path = "support/echo_node.rs"]
mod echo_node;
mod plant_support;

use protocol::time::{Duration, Instant};
use sim::assembly::{AssemblyOptions, ScheduledFault, SimAssembly};
use sim::flash::CutMode;
use sim::gpio::Stuck;
use sim::world::SimBusClient;

fn asm() -> SimAssembly {
    SimAssembly::new(&plant_support::lwa4p("III"), AssemblyOptions::default()).unwrap()
}

#[test]
fn scheduled_power_cycle_reboots_the_module_at_its_time() {
    let mut asm = asm();
    asm.schedule(vec![
        (
            Instant::from_millis(30),
            ScheduledFault::Stuck {
                line: 2,
                stuck: Some(Stuck::High),
            },
        ),
        (
            Instant::from_millis(20),
            ScheduledFault::Power {
                module: 1,
                on: false,
            },
        ),
        (
            Instant::from_millis(25),
            ScheduledFault::Power {
                module: 1,
                on: true,
            },
        ),
    ]);
    asm.client().advance_until(Instant::from_millis(19));
    assert_eq!(asm.module(1).snapshot().boots, 1);
    assert!(asm.module(1).snapshot().powered);
    asm.client().advance_until(Instant::from_millis(21));
    assert!(!asm.module(1).snapshot().powered, "off at 20 ms");
    asm.client().advance_until(Instant::from_millis(26));
    let s = asm.module(1).snapshot();
    assert!(s.powered && s.boots == 2, "rebooted at 25 ms: {s:?}");
    assert_eq!(
        asm.module(0).snapshot().boots,
        1,
        "the other module untouched"
    );
    assert_eq!(asm.chain_lines()[2].stuck(), None);
    asm.client().advance_until(Instant::from_millis(31));
    assert_eq!(asm.chain_lines()[2].stuck(), Some(Stuck::High));
}

#[test]
fn scheduled_flash_cut_reboots_the_module_when_the_flash_dies() {
    let mut asm = asm();
    asm.schedule(vec![(
        Instant::from_millis(1),
        ScheduledFault::FlashCut {
            module: 0,
            after_ops: 0,
            mode: CutMode::Clean,
        },
    )]);
    asm.client().advance_until(Instant::from_millis(5));
    assert_eq!(
        asm.module(0).snapshot().boots,
        1,
        "no flash operation, no cut yet"
    );
    // Any flash operation now dies; provoke one directly (the record's inactive slot).
    let r = embedded_storage::nor_flash::NorFlash::erase(
        &mut *asm.module(0).flash.0.borrow_mut(),
        4096,
        4096 + 2048,
    );
    assert!(r.is_err());
    asm.client()
        .advance_until(Instant::from_millis(5) + Duration::from_micros(150));
    assert!(
        !asm.module(0).snapshot().powered,
        "supply cut with the flash"
    );
    asm.client().advance_until(Instant::from_millis(7));
    let s = asm.module(0).snapshot();
    assert!(s.powered && s.boots == 2, "back after 1 ms: {s:?}");
}

#[test]
fn host_stall_keeps_the_frames_that_arrive_meanwhile() {
    let w = echo_node::world_with_node5(3);
    let mut c = SimBusClient::attach(w, sim::bus::NodeConfig::named("host"));
    c.stall(Duration::from_millis(120));
    assert_eq!(c.now(), Instant::from_millis(120));
    let mut hb = 0;
    while let Ok(Some(f)) = c.try_recv() {
        assert_eq!(f.raw_id(), 0x705);
        hb += 1;
    }
    assert_eq!(hb, 3, "heartbeats at 0, 50 and 100 ms wait for the host");
}
