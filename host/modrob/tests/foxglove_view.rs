//! The live Foxglove view end to end: the real `modrob bus --foxglove 127.0.0.1:0` on the
//! simulated plant of assembly II, `modrob control` tracking the paper's trajectory, and a Python
//! WebSocket client speaking `foxglove.sdk.v1` (the SDK's name for the
//! Foxglove WebSocket protocol; it refuses the older `foxglove.websocket.v1`) (tests/py/foxglove_client.py, `websockets`
//! from tests/py/requirements.txt) subscribed to the channels. Fails, not skips, without the peer.
//!
//! Expected values come from the characterization file and the URDF naming rule, written out
//! here, not from the bridge: assembly II's six joint modules PB1.1 … PB3.2.

use std::process::Command;
use std::time::Duration;

use serde_json::Value;

#[path = "support/procs.rs"]
mod procs;
use procs::{Proc, modules, serial};

const RATE: u32 = 250;
const JOINTS: [&str; 6] = [
    "joint1_PB1_1",
    "joint2_PB1_2",
    "joint3_PB2_1",
    "joint4_PB2_2",
    "joint5_PB3_1",
    "joint6_PB3_2",
];

fn client(listen: &str, min_states: u32) -> Value {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = Command::new("python3")
        .arg(root.join("tests/py/foxglove_client.py"))
        .args(["--url", &format!("ws://{listen}"), "--seconds", "8"])
        .args(["--min-states", &min_states.to_string()])
        .output()
        .expect("running python3 tests/py/foxglove_client.py");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "foxglove client failed (is `websockets` installed? pip install -r tests/py/requirements.txt):\n{stderr}"
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "client output is not JSON: {e}: {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

#[test]
fn a_foxglove_client_sees_the_arm_move() {
    let _serial = serial();
    let arm = procs::arm_name("fx", "view");
    let spec = format!("sim-plant:{}#II", modules());
    let rate = RATE.to_string();
    let mut bus = Proc::spawn(&[
        "bus",
        "--arm",
        &arm,
        "--bus",
        &spec,
        "--rate",
        &rate,
        "--max-missed",
        "100000",
        "--duration",
        "60",
        "--foxglove",
        "127.0.0.1:0",
    ]);
    let ev = bus.wait_event("foxglove", Duration::from_secs(30));
    let listen = ev["listen"].as_str().expect("listen address").to_string();
    assert!(listen.starts_with("127.0.0.1:"), "{listen}");
    let m = modules();
    let mut ctl = Proc::spawn(&[
        "control",
        "--arm",
        &arm,
        "--modules",
        &m,
        "--assembly",
        "II",
        "--controller",
        "id",
        "--enable",
        "--duration",
        "20",
    ]);
    bus.wait_event("enabled", Duration::from_secs(30));
    // Let the arm start moving along q_d(t) = ρ sin(πt/10) sin(πt/5).
    std::thread::sleep(Duration::from_millis(1500));
    let seen = client(&listen, 40);
    ctl.sigterm();
    bus.sigterm();
    let _ = ctl.finish(Duration::from_secs(20));
    let (code, _) = bus.finish(Duration::from_secs(20));
    assert_eq!(code, 0, "modrob bus exit status");

    let topics: Vec<&str> = seen["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    for t in [
        "/joint_states",
        "/modrob/torques",
        "/tf",
        "/robot_description",
        "/modrob/modules",
        "/modrob/status",
    ] {
        assert!(
            topics.contains(&t),
            "channel {t} not advertised: {topics:?}"
        );
    }
    let states = seen["states"].as_array().unwrap();
    assert!(states.len() >= 40, "only {} joint states", states.len());
    for s in states {
        let names: Vec<&str> = s["name"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        assert_eq!(names, JOINTS);
        let q = s["position"].as_array().unwrap();
        assert_eq!(q.len(), 6);
        assert_eq!(s["velocity"].as_array().unwrap().len(), 6);
        for (j, v) in q.iter().enumerate() {
            let v = v.as_f64().unwrap();
            // Revolute joints tracking the paper's trajectory: finite, within one turn.
            assert!(
                v.is_finite() && v.abs() < std::f64::consts::PI,
                "joint {j} at {v} rad: {s}"
            );
        }
    }
    let seqs: Vec<u64> = states.iter().map(|s| s["seq"].as_u64().unwrap()).collect();
    assert!(
        seqs.windows(2).all(|w| w[1] > w[0]),
        "cycle numbers not increasing: {seqs:?}"
    );
    // Under control the arm moves: over the states received, some joint travelled > 10 mrad.
    let first = &states[0]["position"];
    let last = &states[states.len() - 1]["position"];
    let travel = (0..6)
        .map(|j| (last[j].as_f64().unwrap() - first[j].as_f64().unwrap()).abs())
        .fold(0.0, f64::max);
    assert!(
        travel > 0.01,
        "the arm did not move: {first} → {last} over {} states",
        states.len()
    );
    // Torques of the controller ride along as effort once commands flow.
    assert!(
        states
            .iter()
            .any(|s| s["effort"].as_array().is_some_and(|e| e.len() == 6)),
        "no joint state carried the commanded torques"
    );
    assert!(
        states.iter().all(|s| s["arm_state"] == "running"),
        "{states:?}"
    );

    let urdf_joints: Vec<&str> = seen["urdf_joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert_eq!(urdf_joints, JOINTS, "joints of /robot_description");
    assert_eq!(
        seen["parameter_len"], seen["urdf_len"],
        "parameter /robot_description"
    );
    assert!(seen["tf_messages"].as_u64().unwrap() > 0, "no /tf message");
    let mods = seen["modules"].as_array().expect("module table");
    let names: Vec<&str> = mods.iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "PB1.1", "PB1.2", "L1", "PB2.1", "PB2.2", "L2", "PB3.1", "PB3.2"
        ]
    );
    let serials: Vec<u64> = mods.iter().map(|m| m["serial"].as_u64().unwrap()).collect();
    assert_eq!(serials, [1001, 1002, 1007, 1003, 1004, 1008, 1005, 1006]);
}

#[test]
fn an_address_in_use_is_refused_naming_it() {
    let _serial = serial();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let arm = procs::arm_name("fx", "busy");
    let spec = format!("sim-plant:{}#II", modules());
    let out = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["bus", "--arm", &arm, "--bus", &spec, "--duration", "5"])
        .args(["--foxglove", &addr])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "started on a taken port: {stderr}");
    assert!(
        stderr.contains(&format!(
            "--foxglove {addr}: cannot start the WebSocket server"
        )),
        "{stderr}"
    );
}
