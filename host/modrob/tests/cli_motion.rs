//! Commanding the arm beyond the paper's trajectory (issue 16 item 3): `modrob control --hold`,
//! `--goto Q1,…,QN [--move-time S]` (minimum-jerk) and `--trajectory FILE.csv` (clamped cubic
//! spline), checked against the records' position, velocity and torque limits before the enable
//! is requested. Expected positions are the targets and rows given here, not computed by the code.

use std::process::Command;
use std::time::Duration;

#[path = "support/procs.rs"]
mod procs;
use procs::{Proc, modules, observe_state, serial};

const TARGET: [f64; 6] = [0.5, -0.3, 0.2, 0.0, 0.4, -0.6];

fn control(args: &[&str]) -> std::process::Output {
    let m = modules();
    Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args([
            "control",
            "--in-process",
            "--modules",
            &m,
            "--assembly",
            "II",
        ])
        .args(args)
        .output()
        .unwrap()
}

fn report(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn final_q(v: &serde_json::Value) -> Vec<f64> {
    v["final_q_rad"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn csv(name: &str, text: &str) -> String {
    let p = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

#[test]
fn goto_reaches_the_target_and_hold_stays() {
    let goto = TARGET.map(|x| x.to_string()).join(",");
    let v = report(&control(&["--goto", &goto, "--duration", "4"]));
    for (j, (q, want)) in final_q(&v).iter().zip(TARGET).enumerate() {
        assert!((q - want).abs() < 1e-4, "joint {}: {q} vs {want}", j + 1);
    }
    let v = report(&control(&["--hold", "--duration", "1"]));
    for q in final_q(&v) {
        assert!(q.abs() < 1e-6, "{v}");
    }
}

#[test]
fn a_table_is_followed_to_its_last_row() {
    let file = csv(
        "motion_ok.csv",
        "t_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad\n\
         0,0,0,0,0,0,0\n\
         1,0.2,0.1,0,0,0,0\n\
         2,0.4,0.2,0.1,0,0,-0.2\n",
    );
    let v = report(&control(&["--trajectory", &file, "--duration", "3"]));
    let last = [0.4, 0.2, 0.1, 0.0, 0.0, -0.2];
    for (j, (q, want)) in final_q(&v).iter().zip(last).enumerate() {
        assert!((q - want).abs() < 1e-3, "joint {}: {q} vs {want}", j + 1);
    }
    assert!(v["tracking"]["max_all"].as_f64().unwrap() < 5e-3, "{v}");
}

#[test]
fn motions_beyond_a_limit_are_refused_naming_where() {
    let refused = |args: &[&str], expected: &[&str]| {
        let out = control(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(out.stdout.is_empty(), "{args:?} ran: {:?}", out.stdout);
        for e in expected {
            assert!(err.contains(e), "{args:?}: {e:?} not in {err}");
        }
    };
    let goto = TARGET.map(|x| x.to_string()).join(",");
    // 0.6 rad in 0.2 s: the minimum-jerk acceleration needs more than joint 2's 48 N·m.
    refused(
        &["--goto", &goto, "--move-time", "0.2", "--duration", "1"],
        &["joint 2 torque", "torque limit 48.0480", "serial 1002"],
    );
    // Beyond the position limit (±π).
    refused(
        &[
            "--goto",
            "0,0,0,0,0,4",
            "--move-time",
            "20",
            "--duration",
            "1",
        ],
        &["joint 6 position", "upper limit 3.1416"],
    );
    refused(
        &["--goto", "0.1,0.2", "--duration", "1"],
        &["--goto has 2 joint values, the arm has 6"],
    );
    // 0.5 rad in 0.1 s on joint 1 (5 rad/s on average): beyond its π/2 rad/s velocity limit. The
    // C² spline starts that swing already in the interval before (row 1), so only "a row" is
    // asserted.
    let fast = csv(
        "motion_fast.csv",
        "0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n1.1,0.5,0,0,0,0,0\n3,0.5,0,0,0,0,0\n",
    );
    refused(
        &["--trajectory", &fast, "--duration", "1"],
        &["row ", "joint 1 velocity", "velocity limit 1.5708"],
    );
    let away = csv("motion_away.csv", "0,0,0.5,0,0,0,0\n1,0,0.5,0,0,0,0\n");
    refused(
        &["--trajectory", &away, "--duration", "1"],
        &["joint 2 is at 0.0000, the trajectory starts at 0.5000"],
    );
    let bad = csv("motion_bad.csv", "t_s,q1\n0,0,0,0,0,0,0\n1,0,x,0,0,0,0\n");
    refused(
        &["--trajectory", &bad, "--duration", "1"],
        &["motion_bad.csv line 3, column 3"],
    );
}

#[test]
fn over_the_real_time_loop_a_refused_motion_never_enables_and_a_good_one_arrives() {
    let _s = serial();
    let arm = procs::arm_name("m", "goto");
    let m = modules();
    let spec = format!("sim-plant:{m}#II");
    let mut bus = Proc::spawn(&[
        "bus",
        "--arm",
        &arm,
        "--bus",
        &spec,
        "--rate",
        "250",
        "--duration",
        "60",
    ]);
    let ctl = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_modrob"))
            .args([
                "control",
                "--arm",
                &arm,
                "--modules",
                &m,
                "--assembly",
                "II",
                "--enable",
            ])
            .args(extra)
            .output()
            .unwrap()
    };
    let goto = TARGET.map(|x| x.to_string()).join(",");
    let out = ctl(&["--goto", &goto, "--move-time", "0.2", "--duration", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("refusing the motion") && err.contains("torque limit"),
        "{err}"
    );
    assert!(!err.contains("enable requested"), "{err}");
    // Nothing was enabled: the arm is still ready, braked at 0.
    let st = observe_state(&arm, Duration::from_secs(5));
    assert_eq!(st.state(), modrob_rt::payload::ArmState::Ready);
    // A feasible move over the loop: after it the controller stops, the arm safe-stops with its
    // brakes on, at the target.
    let out = ctl(&["--goto", &goto, "--move-time", "2", "--duration", "3"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::thread::sleep(Duration::from_millis(300));
    let st = observe_state(&arm, Duration::from_secs(5));
    for (j, want) in TARGET.iter().enumerate() {
        assert!(
            (st.q[j] - want).abs() < 2e-3,
            "joint {}: {} vs {want}",
            j + 1,
            st.q[j]
        );
    }
    bus.sigterm();
    let (_, events) = bus.finish(Duration::from_secs(20));
    let enabled = events.iter().filter(|e| e["event"] == "enabled").count();
    assert_eq!(
        enabled, 1,
        "one enable (the feasible move only): {events:?}"
    );
}
