//! Bad characterization files and bad record files: each gives an error naming the module and field,
//! and the CLI exits non-zero without panicking.

use std::path::PathBuf;
use std::process::Command;

use modrob_records::characterization::CharacterizationFile;

fn data_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/modules/schunk-lwa4p.toml")
}

fn lwa4p() -> String {
    std::fs::read_to_string(data_path()).unwrap()
}

/// The bundled file with the first occurrence of `old` replaced by `new`.
fn edited(old: &str, new: &str) -> String {
    let text = lwa4p();
    assert!(text.contains(old), "{old:?} not in the data file");
    text.replacen(old, new, 1)
}

/// The error message of parsing `text`; every expected fragment must appear in it.
fn parse_error(text: &str, expected: &[&str]) -> String {
    let err = CharacterizationFile::parse(text, "bad.toml").unwrap_err();
    let msg = err.to_string();
    for e in expected {
        assert!(msg.contains(e), "{e:?} not in:\n{msg}");
    }
    msg
}

fn modrob(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(args)
        .output()
        .unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("record_files");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Write `text`, run `modrob record check` on it: must exit 1 (not a panic's 101) with the fragments
/// on stderr.
fn check_fails(name: &str, text: &str, expected: &[&str]) {
    let path = tmp(name);
    std::fs::write(&path, text).unwrap();
    let out = modrob(&["record", "check", path.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{name}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for e in expected {
        assert!(stderr.contains(e), "{name}: {e:?} not in:\n{stderr}");
    }
}

struct Case {
    name: &'static str,
    old: &'static str,
    new: &'static str,
    expected: &'static [&'static str],
}

const CASES: &[Case] = &[
    Case {
        name: "missing_field",
        old: "mass = 3.9\n",
        new: "",
        expected: &[
            "module PB1.1 (serial 1001)",
            "distal",
            "missing field `mass`",
            "line 40",
        ],
    },
    Case {
        name: "unknown_field",
        old: "gear_ratio = 160.0",
        new: "gear_ratio = 160.0\ngear_ration = 160.0",
        expected: &[
            "module PB1.1 (serial 1001)",
            "joint.gear_ration",
            "unknown field `gear_ration`",
            "line 56",
        ],
    },
    Case {
        name: "wrong_type",
        old: "torque_constant = 0.1",
        new: "torque_constant = \"0.1\"",
        expected: &[
            "module PB3.1 (serial 1005)",
            "joint.torque_constant",
            "invalid type",
            "line 194",
        ],
    },
    Case {
        name: "nan",
        old: "mass = 1.62",
        new: "mass = nan",
        expected: &["module L1 (serial 1007): link.mass: not a finite number"],
    },
    Case {
        name: "negative_mass",
        old: "mass = 1.62",
        new: "mass = -1.62",
        expected: &["module L1 (serial 1007): link.mass: must be >= 0, is -1.62"],
    },
    Case {
        name: "non_physical_inertia",
        old: "inertia = [[0.004, 0.0, 0.0], [0.0, 0.0039, 0.0], [0.0, 0.0, 0.0006]]",
        new: "inertia = [[0.004, 0.0, 0.0], [0.0, 0.0039, 0.0], [0.0, 0.0, 0.009]]",
        expected: &[
            "module EE (serial 1009): link.inertia: not physically consistent",
            "triangle",
        ],
    },
    Case {
        name: "asymmetric_inertia",
        old: "[1e-06, 0.017132, 0.003742]",
        new: "[2e-06, 0.017132, 0.003742]",
        expected: &[
            "module L1 (serial 1007): link.inertia: inertia tensor is not symmetric",
            "[0][1] = 0.000001",
        ],
    },
    Case {
        name: "duplicate_serial",
        old: "serial = 1009",
        new: "serial = 1001",
        expected: &[
            "module EE (serial 1001): serial: duplicate serial 1001, also used by module PB1.1",
        ],
    },
    Case {
        name: "duplicate_name",
        old: "name = \"L2\"",
        new: "name = \"L1\"",
        expected: &["module L1 (serial 1008): name: duplicate module name \"L1\""],
    },
    Case {
        name: "unknown_module_in_assembly",
        old: "\"PB3.2\", \"EE\"]",
        new: "\"PB3.2\", \"EF\"]",
        expected: &["assembly I: modules[8] names unknown module \"EF\""],
    },
    Case {
        name: "joint_without_joint_table",
        old: "[module.joint]\ntype = \"revolute\"\ndelta = 0.0\nlower_limit = -3.141592653589793\nupper_limit = 3.141592653589793\nrotor_inertia = 2.7e-05\ngear_ratio = 160.0\nviscous_friction = 14.79\ncoulomb_friction = 7.95\ntorque_constant = 0.0429\ncurrent_limit = 7.0\n",
        new: "",
        expected: &["module PB1.1 (serial 1001): joint: missing [module.joint] table"],
    },
    Case {
        name: "name_too_long",
        old: "name = \"EE\"",
        new: "name = \"EE-with-a-long-name\"",
        expected: &["name: \"EE-with-a-long-name\" is 19 bytes long, at most 16"],
    },
    Case {
        name: "limits_reversed",
        old: "lower_limit = -3.141592653589793\nupper_limit = 3.141592653589793",
        new: "lower_limit = 3.141592653589793\nupper_limit = -3.141592653589793",
        expected: &[
            "module PB1.1 (serial 1001): joint.upper_limit: lower_limit (3.1415927) must be less than upper_limit",
        ],
    },
    Case {
        name: "zero_gear_ratio",
        old: "gear_ratio = 100.0",
        new: "gear_ratio = 0.0",
        expected: &["module PB3.1 (serial 1005): joint.gear_ratio: must be > 0, is 0"],
    },
    Case {
        name: "bad_kind",
        old: "kind = \"link\"",
        new: "kind = \"lnk\"",
        expected: &["module L1 (serial 1007)", "unknown variant `lnk`"],
    },
    Case {
        name: "syntax",
        old: "serial = 1002",
        new: "serial = = 1002",
        expected: &["line 64"],
    },
];

#[test]
fn the_bundled_file_is_valid() {
    let file = CharacterizationFile::load(&data_path()).unwrap();
    assert_eq!(file.modules().len(), 9);
    let out = modrob(&["record", "check", data_path().to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("9 modules, 3 assemblies"), "{stdout}");
    assert!(stdout.contains("187 bytes"), "{stdout}");
}

#[test]
fn every_bad_file_case_is_an_error_naming_module_and_field() {
    for c in CASES {
        let text = edited(c.old, c.new);
        parse_error(&text, c.expected);
        check_fails(c.name, &text, c.expected);
    }
}

#[test]
fn every_problem_is_reported_on_its_own_line() {
    let text = edited("mass = 1.62", "mass = -1.62").replacen(
        "coulomb_friction = 1.95",
        "coulomb_friction = -1.0",
        1,
    );
    let err = CharacterizationFile::parse(&text, "bad.toml").unwrap_err();
    let problems = err.problems();
    assert_eq!(problems.len(), 2, "{problems:?}");
    assert_eq!(
        problems[0],
        "module PB3.1 (serial 1005): joint.coulomb_friction: must be >= 0, is -1"
    );
    assert_eq!(
        problems[1],
        "module L1 (serial 1007): link.mass: must be >= 0, is -1.62"
    );
    let path = tmp("two_problems.toml");
    std::fs::write(&path, &text).unwrap();
    let out = modrob(&["record", "check", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 2);
}

#[test]
fn optional_fields_override_the_defaults() {
    let text = edited(
        "serial = 1005",
        "serial = 1005\nvendor_id = 0x1234\nproduct_code = 77\nrevision = 3",
    )
    .replacen(
        "current_limit = 2.0",
        "current_limit = 2.0\nvelocity_limit = 1.25\ntorque_limit = 15.0\nrated_torque = 12.5",
        1,
    );
    let file = CharacterizationFile::parse(&text, "opt.toml").unwrap();
    let rec = file.module("PB3.1").unwrap();
    assert_eq!(
        (
            rec.identity.vendor_id,
            rec.identity.product_code,
            rec.identity.revision
        ),
        (0x1234, 77, 3)
    );
    let j = rec.joint().unwrap().joint;
    assert_eq!(
        (j.velocity_limit, j.torque_limit, j.rated_torque),
        (1.25, 15.0, 12.5)
    );
    // Defaults elsewhere: PB3.2 has torque limit k_τ k_r c_max = 0.1 · 100 · 2 = 20 N·m.
    let j = file.module("PB3.2").unwrap().joint().unwrap().joint;
    assert_eq!((j.torque_limit, j.rated_torque), (20.0, 20.0));
    assert_eq!(file.module("PB3.2").unwrap().identity.product_code, 1);
    assert_eq!(file.module("EE").unwrap().identity.product_code, 3);
}

#[test]
fn encode_decode_cli_and_corrupted_records() {
    let bin = tmp("pb31.bin");
    let out = modrob(&[
        "record",
        "encode",
        data_path().to_str().unwrap(),
        "--module",
        "PB3.1",
        "-o",
        bin.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("187 bytes"));
    let bytes = std::fs::read(&bin).unwrap();
    assert_eq!(bytes.len(), 187);

    let out = modrob(&["record", "decode", bin.to_str().unwrap()]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("module PB3.1 (serial 1005)") && text.contains("gear ratio 100"),
        "{text}"
    );

    let out = modrob(&["record", "decode", bin.to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["name"], "PB3.1");
    assert_eq!(v["kind"], "joint");
    assert_eq!(v["joint"]["type"], "revolute");
    assert_eq!(v["joint"]["gear_ratio"].as_f64(), Some(100.0));
    assert_eq!(v["distal"]["com"][2].as_f64(), Some(-0.063));
    assert_eq!(v["distal"]["inertia"][0][0].as_f64(), Some(0.01282));

    // Truncated, bit-flipped, wrong version, empty, unknown module: all exit 1 with a message.
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("truncated.bin", bytes[..100].to_vec(), "CRC mismatch"),
        (
            "flipped.bin",
            {
                let mut b = bytes.clone();
                b[60] ^= 0x10;
                b
            },
            "CRC mismatch",
        ),
        (
            "version.bin",
            {
                let mut b = bytes.clone();
                b[0] = 9;
                b
            },
            "unsupported record version 9",
        ),
        ("empty.bin", Vec::new(), "record too short: 0 bytes"),
    ];
    for (name, content, expected) in cases {
        let p = tmp(name);
        std::fs::write(&p, content).unwrap();
        let out = modrob(&["record", "decode", p.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {stderr}");
        assert!(stderr.contains(expected), "{name}: {stderr}");
    }
    let out = modrob(&[
        "record",
        "encode",
        data_path().to_str().unwrap(),
        "--module",
        "PB9",
        "-o",
        bin.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no module named \"PB9\""));
    let out = modrob(&["record", "check", "/nonexistent/file.toml"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/file.toml: cannot read"));
}

#[test]
fn encode_refuses_an_invalid_file() {
    let path = tmp("invalid_for_encode.toml");
    std::fs::write(&path, edited("mass = 1.62", "mass = -1.62")).unwrap();
    let bin = tmp("never_written.bin");
    let _ = std::fs::remove_file(&bin);
    let out = modrob(&[
        "record",
        "encode",
        path.to_str().unwrap(),
        "--module",
        "PB1.1",
        "-o",
        bin.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("link.mass"));
    assert!(!bin.exists());
}
