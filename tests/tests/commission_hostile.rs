//! Commissioning against hostile nodes on the simulated bus (issue 13, items 4 and 10):
//!
//! | hostile node | outcome |
//! |---|---|
//! | a module that stalls mid block upload while a jammer floods its SDO channel with out-of-sequence segments | refused at the SDO timeout: `Sdo` timeout naming node and serial (not: running forever) |
//! | the same with SDO retries that would last 1 s | refused at the upload's phase bound (200 ms), naming the node |
//! | the same, with a stop request (SIGINT/SIGTERM flag) | ends with `Interrupted` within one wait slice |
//! | no module answers while a node floods the bus | the error names the traffic (frames, ids), not the hardware |
//! | no module answers on a silent bus | the hardware diagnosis (nothing connected, no power, chain line) |
//!
//! Every run is on its own thread under a wall-clock guard: a commissioning that never ends fails
//! the test instead of hanging it.

mod sim_common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration as WallDuration, Instant as WallInstant};

use modrob_canopen::commission::{CommissionOptions, StopFlag, commission};
use modrob_lab::sim_bus::SimBus;
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::hostile::{Flooder, SdoJammer};
use sim_common::lwa4p;

fn asm() -> SimBus<SimAssembly> {
    SimBus(SimAssembly::new(&lwa4p("I"), AssemblyOptions::default()).unwrap())
}

/// Commissions the assembly `setup` builds with `opts` on a thread; the error's `Debug` and
/// `Display` texts, or `Ok(modules)`; panics if it has not ended after `guard` of wall time.
fn guarded(
    guard: WallDuration,
    opts: CommissionOptions,
    setup: fn() -> SimBus<SimAssembly>,
) -> Result<usize, (String, String)> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut a = setup();
        let r = commission(&mut a, &opts)
            .map(|c| c.modules.len())
            .map_err(|e| (format!("{e:?}"), e.to_string()));
        let _ = tx.send(r);
    });
    rx.recv_timeout(guard)
        .unwrap_or_else(|_| panic!("commissioning did not end within {guard:?} of wall time"))
}

fn jammed() -> SimBus<SimAssembly> {
    let mut a = asm();
    SdoJammer::attach(&mut a, 1, Duration::from_millis(1)).unwrap();
    a
}

fn once() -> CommissionOptions {
    CommissionOptions {
        attempts: 1,
        ..CommissionOptions::virtual_time()
    }
}

#[test]
fn a_jammed_record_upload_times_out_naming_the_node() {
    let (dbg, msg) = guarded(WallDuration::from_secs(60), once(), jammed).unwrap_err();
    assert!(
        dbg.starts_with("Sdo { phase: Upload, node: 2, serial: 1002, index: 8192, sub: 0, failure: Local { code: Timeout"),
        "{dbg}"
    );
    assert!(msg.contains("node 2 (serial 1002)"), "{msg}");
}

#[test]
fn the_upload_phase_bound_ends_what_sdo_retries_would_prolong() {
    let mut o = once();
    // 200 retries × 5 ms: 1 s of SDO attempts; the upload's bound is 200 ms.
    o.sdo.retries = 200;
    assert_eq!(o.timeouts.upload_per_module, Duration::from_millis(200));
    let (dbg, msg) = guarded(WallDuration::from_secs(60), o, jammed).unwrap_err();
    assert!(dbg.starts_with("Bus { phase: Upload"), "{dbg}");
    assert_eq!(
        msg,
        "record upload: record upload of node 2 (serial 1002) did not end within its bound of 200 ms"
    );
}

static STOP: AtomicBool = AtomicBool::new(false);

#[test]
fn a_stop_request_ends_a_stuck_upload_at_once() {
    let mut o = once();
    // Without the stop, this would run for hours of virtual time.
    o.sdo.retries = 255;
    o.sdo.timeout = Duration::from_secs(1);
    o.timeouts = modrob_canopen::commission::PhaseTimeouts::all(Duration::from_secs(3600));
    o.stop = Some(StopFlag(&STOP));
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut a = jammed();
        let r = commission(&mut a, &o).map(|c| c.modules.len());
        let _ = tx.send(r.map_err(|e| (format!("{e:?}"), e.to_string())));
    });
    std::thread::sleep(WallDuration::from_millis(300));
    assert!(
        rx.try_recv().is_err(),
        "commissioning ended before the stop request"
    );
    let t = WallInstant::now();
    STOP.store(true, Ordering::Relaxed);
    let r = rx
        .recv_timeout(WallDuration::from_secs(10))
        .expect("commissioning did not end within 10 s of the stop request");
    let took = t.elapsed();
    let (dbg, msg) = r.unwrap_err();
    assert!(
        dbg.starts_with("Bus { phase: Upload, source: Interrupted"),
        "{dbg}"
    );
    assert_eq!(msg, "record upload: interrupted by SIGINT/SIGTERM");
    eprintln!("stop request → commissioning ended in {took:?}");
    assert!(took < WallDuration::from_secs(1), "took {took:?}");
}

fn unpowered(a: &mut SimBus<SimAssembly>) {
    for k in 0..a.len() {
        a.set_power(k, false);
    }
}

fn flooded() -> SimBus<SimAssembly> {
    let mut a = asm();
    unpowered(&mut a);
    Flooder::attach(&mut a, 0x123, Duration::from_micros(150)).unwrap();
    a
}

fn silent() -> SimBus<SimAssembly> {
    let mut a = asm();
    unpowered(&mut a);
    a
}

#[test]
fn no_answer_under_a_flood_names_the_traffic() {
    let (dbg, msg) = guarded(WallDuration::from_secs(60), once(), flooded).unwrap_err();
    eprintln!("{msg}");
    assert!(dbg.starts_with("NoAnswerBusBusy"), "{dbg}");
    assert!(
        msg.starts_with("addressing: no unconfigured module answered LSS while the bus carried ")
            && msg.contains("foreign frame(s) (ids 0x123)")
            && !msg.contains("nothing connected"),
        "{msg}"
    );
}

#[test]
fn no_answer_on_a_silent_bus_keeps_the_hardware_diagnosis() {
    let (dbg, msg) = guarded(WallDuration::from_secs(60), once(), silent).unwrap_err();
    assert_eq!(dbg, "NoModules");
    assert!(msg.contains("nothing connected, no power"), "{msg}");
}
