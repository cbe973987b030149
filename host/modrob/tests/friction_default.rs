//! One friction default: `modrob sim` and `modrob experiment` simulate the same true plant
//! friction for the same assembly and `--seed` (assembly-dependent, the default of both), and
//! the same nominal friction with `--plant-friction nominal`. `sim` prints its plant's friction
//! on stderr; `experiment --json` has it as `friction_true`.

use std::process::Command;

fn sim_friction(extra: &[&str]) -> Vec<[f64; 2]> {
    let out = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["sim", "--assembly", "I", "--duration", "0.001"])
        .args(extra)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.starts_with("modrob sim: plant friction"))
        .unwrap_or_else(|| panic!("no friction line in {stderr}"));
    let list = line.split("beta_c N*m: ").nth(1).unwrap();
    list.split(", ")
        .map(|j| {
            let v: Vec<f64> = j
                .split_whitespace()
                .skip(1)
                .map(|x| x.parse().unwrap())
                .collect();
            [v[0], v[1]]
        })
        .collect()
}

fn experiment_friction(extra: &[&str]) -> Vec<[f64; 2]> {
    let out = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args([
            "experiment",
            "--assembly",
            "I",
            "--controller",
            "pbafc",
            "--duration",
            "0.01",
            "--json",
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["friction_true"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| {
            [
                j["beta_v_nms_per_rad"].as_f64().unwrap(),
                j["beta_c_nm"].as_f64().unwrap(),
            ]
        })
        .collect()
}

/// Equal to 1e-12 relative (the JSON path may differ in the last bit).
fn same(a: &[[f64; 2]], b: &[[f64; 2]]) -> bool {
    a.len() == b.len()
        && a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(y.abs()))
}

#[test]
fn sim_and_experiment_simulate_the_same_friction_by_default() {
    let sim1 = sim_friction(&[]);
    assert_eq!(sim1.len(), 6);
    let e1 = experiment_friction(&[]);
    assert!(
        same(&sim1, &e1),
        "default, seed 1: sim {sim1:?}, experiment {e1:?}"
    );
    let sim7 = sim_friction(&["--seed", "7"]);
    let e7 = experiment_friction(&["--seed", "7"]);
    assert!(same(&sim7, &e7), "seed 7: sim {sim7:?}, experiment {e7:?}");
    assert!(!same(&sim1, &sim7), "the seed draws the factors");
    let nominal = sim_friction(&["--plant-friction", "nominal"]);
    let en = experiment_friction(&["--plant-friction", "nominal"]);
    assert!(
        same(&nominal, &en),
        "nominal: sim {nominal:?}, experiment {en:?}"
    );
    // The records' values (data/modules/schunk-lwa4p.toml, PB1.1), as stored (f32).
    assert_eq!(nominal[0], [f64::from(14.79f32), f64::from(7.95f32)]);
    assert!(!same(&sim1, &nominal));
}
