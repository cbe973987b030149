//! The two-process real-time loop over a kernel CAN interface, with the real binaries:
//! `modrob sim --socketcan vcan0` (the modules and the plant, in real time), `modrob bus --bus
//! socketcan:vcan0` (commissioning, then the SYNC/PDO bus cycle) and `modrob control` (the
//! model from the records the bus published) tracking the paper's trajectory.
//!
//! Runs when `MODROB_VCAN` names a kernel CAN interface (`scripts/vcan-guest`), FAILS when it is
//! then missing, passes after saying it was skipped otherwise. Inside a TCG guest nothing is
//! real time: 250 Hz and the tolerant limits of `rt_can.rs`; the round trip and the misses are
//! printed (`modrob bench loop` and the README's figures are the place for speed).

use std::time::Duration;

#[path = "support/procs.rs"]
mod procs;
use procs::{Proc, modules, serial, vcan};

/// `modrob bus` limits that ride out stalls of a loaded machine (as in `rt_can.rs`).
const TOLERANT: [&str; 6] = [
    "--consumer-timeout-ms",
    "1000",
    "--max-tpdo-misses",
    "50",
    "--heartbeat-timeout-ms",
    "2000",
];

/// Assembly II over the kernel interface: commissioned by the bus process, tracked by an ID
/// controller that takes its model from the bus's records, for 2 s; the tracking error stays
/// small and the bus process ends cleanly on SIGTERM with its summary.
#[test]
fn the_real_time_loop_over_socketcan_tracks_the_trajectory() {
    let Some(iface) = vcan("the_real_time_loop_over_socketcan") else {
        return;
    };
    let _g = serial();
    let arm = procs::arm_name("v", "loop");
    let m = modules();
    let mut sim = Proc::spawn(&[
        "sim",
        "--modules",
        &m,
        "--assembly",
        "II",
        "--socketcan",
        &iface,
        "--duration",
        "300",
        "--command-deadline-ms",
        "1000",
        // The plant these tests were written against (the default is assembly-dependent).
        "--plant-friction",
        "nominal",
    ]);
    sim.wait_line(Duration::from_secs(60), |l| l.contains("on socketcan"));
    let spec = format!("socketcan:{iface}");
    let mut bus = Proc::spawn(
        &[
            "bus",
            "--arm",
            &arm,
            "--bus",
            &spec,
            "--rate",
            "250",
            "--max-missed",
            "25",
            "--duration",
            "300",
            "--watchdog-ms",
            "100000",
        ]
        .into_iter()
        .chain(TOLERANT)
        .collect::<Vec<_>>(),
    );
    let c = bus.wait_event("commissioned", Duration::from_secs(120));
    assert_eq!(c["joints"], 6, "{c}");
    let mut ctl = Proc::spawn(&[
        "control",
        "--arm",
        &arm,
        "--controller",
        "id",
        "--enable",
        "--duration",
        "2",
    ]);
    bus.wait_event("enabled", Duration::from_secs(60));
    let (code, out) = ctl.finish(Duration::from_secs(120));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "duration", "{out:?}");
    let t = &out[0]["tracking"];
    eprintln!(
        "socketcan:{iface} loop, ID: rms {} max {} rad",
        t["rms_all"], t["max_all"]
    );
    assert!(t["max_all"].as_f64().unwrap() < 2e-2, "{t}");
    bus.sigterm();
    let (code, out) = bus.finish(Duration::from_secs(60));
    assert_eq!(code, 0, "{out:?}");
    let s = out
        .iter()
        .find(|v| v.get("summary").is_some())
        .unwrap_or_else(|| panic!("no summary in {out:?}"));
    eprintln!("socketcan:{iface} bus summary: {s}");
    sim.kill9();
}
