//! Joint limits enforced end to end (issue 13 item 1), with the real `modrob bus` and `modrob
//! control` binaries: a characterization file whose joints are limited to ±0.05 rad and
//! 0.01 rad/s (the bundled LWA-4P file with its limits rewritten, in a temp dir) passes `record
//! check`, and an enabled inverse-dynamics controller tracking the paper trajectory must be
//! stopped by the bus process naming joint, limit and value — on the plant alone (`sim-plant:`),
//! on the in-process simulated CAN bus with the firmware in the loop (`sim:`) and over
//! socketcand (`modrob sim --socketcand`); with the host check off (`--no-limit-check`, a buggy
//! host) the module firmware alone stops the arm (CiA 402 fault, limit EMCY).
//!
//! Debug builds on a shared 2-core VM: 250 Hz, tolerant CAN timeouts (as `rt_can.rs`).

use std::path::PathBuf;
use std::time::Duration;

use serde_json::Value;

#[path = "support/procs.rs"]
mod procs;
use procs::{Proc, observe_state, serial};

fn arm(name: &str) -> String {
    procs::arm_name("l", name)
}

const POS: f64 = 0.05;
const VEL: f64 = 0.01;

/// The bundled file with every joint limited to ±`pos` rad and, if `vel`, `vel` rad/s; written
/// to a fresh temp dir. Panics if the bundled file no longer has the lines it rewrites.
fn tight_file(tag: &str, pos: f64, vel: Option<f64>) -> PathBuf {
    let src = modrob_records::BUNDLED_LWA4P_TOML.to_string();
    let lower = "lower_limit = -3.141592653589793";
    let upper = "upper_limit = 3.141592653589793";
    assert_eq!(src.matches(lower).count(), 6, "bundled file changed");
    assert_eq!(src.matches(upper).count(), 6, "bundled file changed");
    assert!(!src.contains("velocity_limit"), "bundled file changed");
    let upper_new = match vel {
        Some(v) => format!("upper_limit = {pos}\nvelocity_limit = {v}"),
        None => format!("upper_limit = {pos}"),
    };
    let out = src
        .replace(lower, &format!("lower_limit = -{pos}"))
        .replace(upper, &upper_new);
    let dir = std::env::temp_dir().join(format!("modrob-limits-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("tight.toml");
    std::fs::write(&path, out).unwrap();
    path
}

fn run_to_end(args: &[&str]) -> (i32, String) {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr),
    )
}

/// Checks a limit safe-stop event line: joint 1..=6, a named limit of the tight file, the
/// measured value beyond it, and bounded: at most `overshoot` beyond.
fn check_limit_event(ev: &Value, overshoot_pos: f64, overshoot_vel: f64) -> (u64, String) {
    assert_eq!(ev["event"], "safe-stop", "{ev}");
    assert_eq!(ev["reason"], "limit", "{ev}");
    let joint = ev["joint"].as_u64().unwrap();
    assert!((1..=6).contains(&joint), "{ev}");
    let limit = ev["limit"].as_str().unwrap().to_string();
    let lv = ev["limit_value"].as_f64().unwrap();
    let m = ev["measured"].as_f64().unwrap();
    let (want, over) = match limit.as_str() {
        "upper_limit" => (POS, overshoot_pos),
        "lower_limit" => (-POS, overshoot_pos),
        "velocity_limit" => (VEL, overshoot_vel),
        "-velocity_limit" => (-VEL, overshoot_vel),
        other => panic!("limit {other:?}: {ev}"),
    };
    assert!(
        (lv - want).abs() < 1e-6,
        "limit value {lv}, want {want}: {ev}"
    );
    // Beyond the limit, in its direction, by a bounded amount.
    assert!(m * want.signum() > want.abs(), "{ev}");
    assert!(
        (m - want).abs() <= over,
        "measured {m} more than {over} beyond {want}: {ev}"
    );
    let msg = ev["message"].as_str().unwrap();
    assert!(
        msg.contains(&format!("joint {joint}")) && msg.contains(&limit),
        "{ev}"
    );
    (joint, limit)
}

/// After the stop: the published state is safe stop, every joint braked, |q| within the limit
/// plus `overshoot`.
fn check_stopped_within(arm: &str, overshoot: f64) {
    use modrob_rt::payload::{ArmState, JOINT_BRAKED};
    std::thread::sleep(Duration::from_millis(200));
    let s = observe_state(arm, Duration::from_secs(5));
    assert_eq!(s.state(), ArmState::SafeStop);
    for j in 0..s.n as usize {
        assert!(
            s.status[j] & JOINT_BRAKED != 0,
            "joint {} not braked",
            j + 1
        );
        assert!(
            s.q[j].abs() <= POS + overshoot,
            "joint {}: |q| = {} beyond {POS} + {overshoot}",
            j + 1,
            s.q[j].abs()
        );
    }
}

/// The controller saw the safe stop and says why.
fn check_controller(ctl: &mut Proc) {
    let (code, out) = ctl.finish(Duration::from_secs(60));
    assert_eq!(
        code, 2,
        "a safe stop ends the controller with status 2: {out:?}"
    );
    assert_eq!(out[0]["exit"], "safe-stop", "{out:?}");
    let d = out[0]["detail"].as_str().unwrap();
    assert!(d.contains("limit") && d.contains("joint"), "{d}");
}

/// The bus process on the plant alone (`sim-plant:`), 250 Hz, misses never stopping the arm.
fn plant_bus(arm: &str, spec: &str) -> Proc {
    Proc::spawn(&[
        "bus",
        "--arm",
        arm,
        "--bus",
        spec,
        "--rate",
        "250",
        "--max-missed",
        "100000",
        "--duration",
        "60",
    ])
}

/// The ID controller with assembly II of the tight file `file`.
fn file_controller(arm: &str, file: &str) -> Proc {
    Proc::spawn(&[
        "control",
        "--arm",
        arm,
        "--modules",
        file,
        "--assembly",
        "II",
        "--controller",
        "id",
        "--enable",
        "--duration",
        "10",
    ])
}

#[test]
fn a_tight_file_passes_record_check() {
    let f = tight_file("check", POS, Some(VEL));
    let (code, out) = run_to_end(&["record", "check", f.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}");
}

#[test]
fn sim_plant_bus_safe_stops_at_the_velocity_limit_naming_joint_limit_and_value() {
    let _s = serial();
    let f = tight_file("plant-v", POS, Some(VEL));
    let file = f.display().to_string();
    let arm = arm("plant-v");
    let spec = format!("sim-plant:{file}#II");
    let mut bus = plant_bus(&arm, &spec);
    let mut ctl = file_controller(&arm, &file);
    bus.wait_event("enabled", Duration::from_secs(30));
    let ev = bus.wait_event("safe-stop", Duration::from_secs(30));
    eprintln!("sim-plant: {ev}");
    // The trajectory starts at rest at q = 0: the velocity limit trips first, one period
    // (4 ms) of the ID controller's acceleration after the limit at most.
    let (_, limit) = check_limit_event(&ev, 0.005, 0.01);
    assert!(limit.contains("velocity"), "{ev}");
    check_stopped_within(&arm, 0.0);
    check_controller(&mut ctl);
    bus.sigterm();
    let (code, _) = bus.finish(Duration::from_secs(20));
    assert_eq!(code, 0);
}

#[test]
fn sim_plant_bus_safe_stops_at_the_position_limit() {
    let _s = serial();
    // Position limits only (the default velocity limit): the paper trajectory leaves ±0.05 rad
    // within a second.
    let f = tight_file("plant-p", POS, None);
    let file = f.display().to_string();
    let arm = arm("plant-p");
    let spec = format!("sim-plant:{file}#II");
    let mut bus = plant_bus(&arm, &spec);
    let mut ctl = file_controller(&arm, &file);
    let ev = bus.wait_event("safe-stop", Duration::from_secs(30));
    eprintln!("sim-plant: {ev}");
    // Joint speeds near 0.05 rad are below 0.5 rad/s: one 4 ms period moves < 2 mrad.
    let (_, limit) = check_limit_event(&ev, 0.002, 0.0);
    assert!(
        limit.ends_with("_limit") && !limit.contains("velocity"),
        "{ev}"
    );
    check_stopped_within(&arm, 0.002);
    check_controller(&mut ctl);
    bus.sigterm();
    let (code, _) = bus.finish(Duration::from_secs(20));
    assert_eq!(code, 0);
}

/// `modrob bus` limits that ride out stalls of a loaded machine (as `rt_can.rs`).
const TOLERANT: [&str; 8] = [
    "--consumer-timeout-ms",
    "1000",
    "--max-tpdo-misses",
    "50",
    "--heartbeat-timeout-ms",
    "2000",
    "--max-missed",
    "100000",
];

fn sim_can_bus(arm: &str, file: &str, extra: &[&str]) -> Proc {
    let spec = format!("sim:{file}#II");
    let mut args = vec![
        "bus",
        "--arm",
        arm,
        "--bus",
        &spec,
        "--rate",
        "250",
        "--duration",
        "60",
        "--command-deadline-ms",
        "1000",
    ];
    args.extend_from_slice(&TOLERANT);
    args.extend_from_slice(extra);
    Proc::spawn(&args)
}

/// The controller with the model from the bus's records.
fn bus_model_controller(arm: &str) -> Proc {
    Proc::spawn(&[
        "control",
        "--arm",
        arm,
        "--controller",
        "id",
        "--enable",
        "--duration",
        "10",
    ])
}

#[test]
fn sim_can_bus_safe_stops_before_the_firmware_has_to() {
    let _s = serial();
    let f = tight_file("can", POS, Some(VEL));
    let arm = arm("can");
    let mut bus = sim_can_bus(&arm, &f.display().to_string(), &[]);
    bus.wait_event("commissioned", Duration::from_secs(60));
    let mut ctl = bus_model_controller(&arm);
    let ev = bus.wait_event("safe-stop", Duration::from_secs(60));
    eprintln!("sim: {ev}");
    check_limit_event(&ev, 0.005, 0.01);
    check_stopped_within(&arm, 0.005);
    check_controller(&mut ctl);
    bus.sigterm();
    let (code, out) = bus.finish(Duration::from_secs(20));
    // The host stopped first: no module faulted (an EMCY would have ended the bus with an
    // arm-fault).
    assert_eq!(code, 0, "{out:?}");
    assert!(out.iter().all(|v| v["event"] != "arm-fault"), "{out:?}");
}

#[test]
fn with_the_host_check_off_the_firmware_alone_stops_the_arm_naming_the_limit() {
    let _s = serial();
    let f = tight_file("fw", POS, Some(VEL));
    let arm = arm("fw");
    let mut bus = sim_can_bus(&arm, &f.display().to_string(), &["--no-limit-check"]);
    bus.wait_event("commissioned", Duration::from_secs(60));
    let mut ctl = bus_model_controller(&arm);
    let ev = bus.wait_event("arm-fault", Duration::from_secs(60));
    eprintln!("firmware alone: {ev}");
    let e = ev["error"].as_str().unwrap();
    // The module's EMCY: 0x8400 (velocity) or 0x8612 (position), its manufacturer bytes decoded.
    assert!(
        e.contains("EMCY 0x8400") || e.contains("EMCY 0x8612"),
        "{e}"
    );
    assert!(
        e.contains("velocity_limit") || e.contains("upper_limit") || e.contains("lower_limit"),
        "{e}"
    );
    assert!(e.contains("serial"), "{e}");
    // The measured value in the EMCY: beyond the limit plus the firmware's margin (0.05 rad/s
    // for so low a limit), and bounded.
    let m: f64 = e
        .split("measured ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("no measured value in {e}"));
    if e.contains("velocity_limit") {
        assert!(
            m.abs() > VEL + 0.05 && m.abs() < VEL + 0.05 + 0.02,
            "{m}: {e}"
        );
    }
    let (code, _) = bus.finish(Duration::from_secs(30));
    assert_ne!(code, 0, "the bus ends with the arm fault");
    let (_, out) = ctl.finish(Duration::from_secs(60));
    assert_ne!(out[0]["exit"], "duration", "{out:?}");
}

#[test]
fn socketcand_arm_safe_stops_at_the_limit_too() {
    let _s = serial();
    let f = tight_file("scd", POS, Some(VEL));
    let file = f.display().to_string();
    let arm = arm("scd");
    let (mut sim, port) = procs::sim_socketcand(&[
        "sim",
        "--modules",
        &file,
        "--assembly",
        "II",
        "--socketcand",
        "127.0.0.1:0",
        "--duration",
        "120",
        "--command-deadline-ms",
        "1000",
        // The plant these tests were written against (the default is assembly-dependent).
        "--plant-friction",
        "nominal",
    ]);
    let spec = format!("socketcand:127.0.0.1:{port}/can0");
    let mut args = vec![
        "bus",
        "--arm",
        &arm,
        "--bus",
        &spec,
        "--rate",
        "250",
        "--duration",
        "60",
    ];
    args.extend_from_slice(&TOLERANT);
    let mut bus = Proc::spawn(&args);
    bus.wait_event("commissioned", Duration::from_secs(60));
    let mut ctl = bus_model_controller(&arm);
    let ev = bus.wait_event("safe-stop", Duration::from_secs(60));
    eprintln!("socketcand: {ev}");
    // Wall-clock bus: a stalled cycle may let the joint run a little longer than on `sim:`.
    check_limit_event(&ev, 0.01, 0.02);
    check_controller(&mut ctl);
    bus.sigterm();
    let (code, out) = bus.finish(Duration::from_secs(20));
    assert_eq!(code, 0, "{out:?}");
    assert!(out.iter().all(|v| v["event"] != "arm-fault"), "{out:?}");
    sim.sigterm();
    let _ = sim.finish(Duration::from_secs(20));
}
