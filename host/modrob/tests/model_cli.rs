//! The CLI contract of `modrob model --json`, `modrob dynamics` and `modrob urdf`: field names,
//! known values of LWA-4P I (a_2 = 0.35 m, see model_known.rs), and clear errors on bad input.

use std::process::Command;

fn modrob(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn model_json_has_the_contract_fields() {
    let out = modrob(&["model", "--assembly", "I", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["assembly"], "I");
    assert_eq!(v["joints"], 6);
    assert_eq!(v["base"].as_array().unwrap().len(), 4);
    assert_eq!(v["tool"][3].as_array().unwrap().len(), 4);
    let dh = v["dh"].as_array().unwrap();
    assert_eq!(dh.len(), 6);
    for key in ["joint", "a", "alpha", "d", "gamma", "p", "n"] {
        assert!(dh[0].get(key).is_some(), "dh field {key}");
    }
    assert_eq!(dh[1]["joint"], "revolute");
    assert!((dh[1]["a"].as_f64().unwrap() - 0.35).abs() < 1e-6);
    let b = &v["bodies"][0];
    assert!((b["mass"].as_f64().unwrap() - 3.9).abs() < 1e-6);
    assert_eq!(b["com"].as_array().unwrap().len(), 3);
    assert_eq!(b["inertia_com"].as_array().unwrap().len(), 3);
}

#[test]
fn dynamics_output_and_errors() {
    let dir = std::env::temp_dir().join(format!("modrob_model_cli_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let states = dir.join("states.json");
    // At q = 0 with no motion, the modified RNEA is pure gravity and rotor/friction are 0.
    std::fs::write(
        &states,
        r#"[{"q":[0,0,0,0,0,0],"dq":[0,0,0,0,0,0],"dq_ref":[0,0,0,0,0,0],"ddq":[0,0,0,0,0,0]},
            {"q":[0.1,-0.2,0.3,0,0.5,0],"dq":[0.5,0,-1,0,0,0],"dq_ref":[0.2,0,0,0,0,0],"ddq":[1,0,0,0,0,0]}]"#,
    )
    .unwrap();
    let s = states.to_str().unwrap();
    let out = modrob(&["dynamics", "--assembly", "I", "--states", s]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let v = v.as_array().unwrap();
    assert_eq!(v.len(), 2);
    for key in [
        "tau",
        "rotor",
        "friction",
        "gravity",
        "mass_matrix",
        "tool_pose",
    ] {
        assert!(v[0].get(key).is_some(), "field {key}");
    }
    assert_eq!(v[0]["tau"], v[0]["gravity"]);
    // friction = β_v q̇ + β_c sign(q̇): joint 1 of PB1.1, β_v = 14.79, β_c = 7.95 (f32-stored).
    let f1 = v[1]["friction"][0].as_f64().unwrap();
    assert!((f1 - (14.79 * 0.5 + 7.95)).abs() < 1e-5, "{f1}");
    let f3 = v[1]["friction"][2].as_f64().unwrap();
    assert!((f3 - (-18.44 - 7.45)).abs() < 1e-5, "{f3}");
    assert_eq!(v[1]["friction"][1].as_f64().unwrap(), 0.0);
    // rotor = k_r² I_m q̈ = 160² · 2.7e-5 · 1.
    assert!((v[1]["rotor"][0].as_f64().unwrap() - 0.6912).abs() < 1e-6);

    std::fs::write(
        &states,
        r#"[{"q":[0,0,0],"dq":[0,0,0,0,0,0],"dq_ref":[0,0,0,0,0,0],"ddq":[0,0,0,0,0,0]}]"#,
    )
    .unwrap();
    let out = modrob(&["dynamics", "--assembly", "I", "--states", s]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("state 0") && err.contains("`q`") && err.contains("6 joints"),
        "{err}"
    );

    let out = modrob(&["model", "--assembly", "NOPE"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("NOPE"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn urdf_has_joints_limits_dynamics_and_tool() {
    let out = modrob(&["urdf", "--assembly", "I"]);
    assert!(out.status.success());
    let u = String::from_utf8_lossy(&out.stdout);
    assert_eq!(u.matches("type=\"revolute\"").count(), 6);
    assert!(u.contains("<joint name=\"tool_fixed\" type=\"fixed\">"));
    assert!(
        u.contains("<dynamics damping=\"14.78999996185"),
        "β_v of joint 1"
    );
    assert!(u.contains("effort="));
    assert_eq!(u.matches("<inertial>").count(), 7);
}
