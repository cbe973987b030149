//! Bringing the arm to rest is bounded whatever the modules do (issue 13, item 4: a signal must
//! end `modrob bus` within 1 s): with every module gone, `CyclicMaster::stop` ends within
//! `STOP_BOUND` of bus time (before: 3 SDO attempts × 100 ms per joint, 1.2 s on assembly III,
//! 1.8 s on I), names a joint, and still sends NMT pre-operational to every joint.

mod sim_common;

use modrob_canopen::commission::{CommissionOptions, commission};
use modrob_canopen::cyclic::{CyclicOptions, STOP_BOUND, configure};
use modrob_lab::sim_bus::SimBus;
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::lwa4p;

#[test]
fn stop_with_every_module_gone_ends_within_its_bound() {
    let recs = lwa4p("III");
    let mut asm = SimBus(
        SimAssembly::new(
            &recs,
            AssemblyOptions {
                plant: Some(PlantConfig::nominal(&recs)),
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    // Real-bus SDO timeouts (100 ms) on the simulated bus.
    let mut m = configure(&mut asm, &c, &CyclicOptions::real_bus(500.0)).unwrap();
    for k in 0..asm.len() {
        asm.set_power(k, false);
    }
    // One node still on the bus that acknowledges frames (sends one frame, then nothing).
    sim::hostile::Flooder::attach(&mut asm, 0x7FF, Duration::from_secs(3600)).unwrap();
    asm.client().world().bus().borrow_mut().enable_trace();
    let t0 = asm.now();
    let e = m.stop(&mut asm).unwrap_err();
    let took = asm.now() - t0;
    eprintln!("stop with every module gone: {took:?}: {e}");
    assert!(took <= STOP_BOUND + Duration::from_millis(1), "{took:?}");
    assert!(e.to_string().contains("node 1"), "{e}");
    // Let the queued frames go out.
    let t = asm.now() + Duration::from_millis(5);
    asm.client().advance_until(t);
    let nmt: Vec<Vec<u8>> = asm
        .client()
        .world()
        .bus()
        .borrow_mut()
        .take_trace()
        .iter()
        .filter(|f| f.frame.raw_id() == 0)
        .map(|f| f.frame.payload().to_vec())
        .collect();
    for node in [1u8, 2, 4, 5] {
        assert!(
            nmt.contains(&vec![0x80, node]),
            "no pre-operational for node {node}: {nmt:?}"
        );
    }
}

/// Assembly III configured with real-bus SDO timeouts (100 ms), then every module unpowered:
/// only a node that acknowledges frames is left on the bus.
fn configured_arm_with_every_module_gone()
-> (SimBus<SimAssembly>, modrob_canopen::cyclic::CyclicMaster) {
    let recs = lwa4p("III");
    let mut asm = SimBus(
        SimAssembly::new(
            &recs,
            AssemblyOptions {
                plant: Some(PlantConfig::nominal(&recs)),
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    let m = configure(&mut asm, &c, &CyclicOptions::real_bus(500.0)).unwrap();
    for k in 0..asm.len() {
        asm.set_power(k, false);
    }
    sim::hostile::Flooder::attach(&mut asm, 0x7FF, Duration::from_secs(3600)).unwrap();
    (asm, m)
}

/// Quick stop (the safe stop of the real-time loop) is bounded like `stop`: before, 2 writes ×
/// 3 SDO attempts × 100 ms per joint (2.4 s on assembly III).
#[test]
fn quick_stop_with_every_module_gone_ends_within_its_bound() {
    let (mut asm, mut m) = configured_arm_with_every_module_gone();
    let t0 = asm.now();
    let e = m.quick_stop(&mut asm).unwrap_err();
    let took = asm.now() - t0;
    eprintln!("quick stop with every module gone: {took:?}: {e}");
    assert!(took <= STOP_BOUND + Duration::from_millis(1), "{took:?}");
    assert!(e.to_string().contains("node 1"), "{e}");
}

/// Enabling (a re-enable after a safe stop) is bounded by `configure_per_joint` per joint; when
/// it fails, disabling every joint again is bounded by `STOP_BOUND` (before: 3 SDO attempts ×
/// 100 ms per joint, 1.2 s on assembly III, after the failed write itself).
#[test]
fn enable_with_every_module_gone_ends_within_its_bound() {
    let (mut asm, mut m) = configured_arm_with_every_module_gone();
    let opts = CyclicOptions::real_bus(500.0);
    // The first write fails after its attempts; then the disable writes share STOP_BOUND.
    let failed_write = opts.sdo.timeout * (u32::from(opts.sdo.retries) + 1);
    let bound = failed_write + STOP_BOUND;
    let t0 = asm.now();
    let e = m.enable(&mut asm).unwrap_err();
    let took = asm.now() - t0;
    eprintln!("enable with every module gone: {took:?} (bound {bound:?}): {e}");
    assert!(took <= bound + Duration::from_millis(1), "{took:?}");
    assert!(e.to_string().contains("node 1"), "{e}");
}
