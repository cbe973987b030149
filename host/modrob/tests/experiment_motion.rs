//! `modrob experiment` commands the arm as `modrob control` does (issue 16 item 3): `--hold`,
//! `--goto Q1,…,QN [--move-time S]`, `--trajectory FILE.csv`, checked against the records'
//! limits before the run starts. The expected reference is the CSV's rows interpolated here, by
//! this file's own clamped cubic spline (not the code under test's), and the limits are the
//! bundled file's numbers.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tmp(name: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&p);
    let _ = std::fs::remove_file(&p);
    p
}

fn experiment(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["experiment", "--assembly", "II", "--controller", "id"])
        .args(args)
        .output()
        .unwrap()
}

/// Rows `t, q1..qN` of the trajectory file used below: at rest at 0, through two waypoints,
/// ending at rest on the last row at 2 s.
const ROWS: [[f64; 7]; 4] = [
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.8, 0.15, 0.1, -0.05, 0.0, 0.1, 0.0],
    [1.4, 0.3, 0.15, 0.05, 0.1, 0.2, -0.1],
    [2.0, 0.4, 0.2, 0.1, 0.1, 0.2, -0.2],
];

/// Clamped cubic spline through `(t[i], y[i])` with zero slope at both ends, evaluated at `x`
/// (the last value after the end): second derivatives from the tridiagonal system of the
/// textbook (Burden & Faires, clamped spline), solved by the Thomas algorithm.
fn clamped_spline(t: &[f64], y: &[f64], x: f64) -> f64 {
    let n = t.len() - 1;
    if x >= t[n] {
        return y[n];
    }
    let h: Vec<f64> = (0..n).map(|i| t[i + 1] - t[i]).collect();
    let slope: Vec<f64> = (0..n).map(|i| (y[i + 1] - y[i]) / h[i]).collect();
    // a[i] M[i-1] + b[i] M[i] + c[i] M[i+1] = d[i]
    let (mut a, mut b, mut c, mut d) = (
        vec![0.0; n + 1],
        vec![0.0; n + 1],
        vec![0.0; n + 1],
        vec![0.0; n + 1],
    );
    b[0] = 2.0 * h[0];
    c[0] = h[0];
    d[0] = 6.0 * slope[0];
    for i in 1..n {
        a[i] = h[i - 1];
        b[i] = 2.0 * (h[i - 1] + h[i]);
        c[i] = h[i];
        d[i] = 6.0 * (slope[i] - slope[i - 1]);
    }
    a[n] = h[n - 1];
    b[n] = 2.0 * h[n - 1];
    d[n] = -6.0 * slope[n - 1];
    for i in 1..=n {
        let w = a[i] / b[i - 1];
        b[i] -= w * c[i - 1];
        d[i] -= w * d[i - 1];
    }
    let mut m = vec![0.0; n + 1];
    m[n] = d[n] / b[n];
    for i in (0..n).rev() {
        m[i] = (d[i] - c[i] * m[i + 1]) / b[i];
    }
    let i = (0..n).rfind(|&i| t[i] <= x).unwrap_or(0);
    let (hi, l, r) = (h[i], x - t[i], t[i + 1] - x);
    m[i] * r.powi(3) / (6.0 * hi)
        + m[i + 1] * l.powi(3) / (6.0 * hi)
        + (y[i] / hi - m[i] * hi / 6.0) * r
        + (y[i + 1] / hi - m[i + 1] * hi / 6.0) * l
}

/// `run.csv` as a header and rows of numbers (empty cells: NaN).
fn read_run_csv(dir: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(dir.join("run.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|c| c.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    (header, rows)
}

#[test]
fn a_csv_trajectory_is_tracked_as_its_rows_interpolated() {
    let file = tmp("experiment_motion.csv");
    let mut text = String::from("t_s,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad\n");
    for r in ROWS {
        let cells: Vec<String> = r.iter().map(f64::to_string).collect();
        text += &cells.join(",");
        text += "\n";
    }
    std::fs::write(&file, text).unwrap();
    let out_dir = tmp("experiment_motion_out");
    let out = experiment(&[
        "--trajectory",
        file.to_str().unwrap(),
        "--duration",
        "3",
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["stable"], true, "{v}");

    let (header, rows) = read_run_csv(&out_dir);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let times: Vec<f64> = ROWS.iter().map(|r| r[0]).collect();
    let (mut worst_ref, mut worst_q) = (0.0f64, 0.0f64);
    for row in &rows {
        let t = row[col("t_s")];
        for j in 0..6 {
            let ys: Vec<f64> = ROWS.iter().map(|r| r[j + 1]).collect();
            let want = clamped_spline(&times, &ys, t);
            let q_d = row[col(&format!("q_d{}_rad", j + 1))];
            let q = row[col(&format!("q{}_rad", j + 1))];
            worst_ref = worst_ref.max((q_d - want).abs());
            worst_q = worst_q.max((q - want).abs());
        }
    }
    assert!(rows.len() >= 1400, "{} rows", rows.len());
    // The reference is the CSV's spline (to round-off); the arm follows it within 5 mrad and
    // ends on the last row.
    assert!(
        worst_ref < 1e-9,
        "reference off the CSV's spline by {worst_ref} rad"
    );
    assert!(
        worst_q < 5e-3,
        "tracked positions off the CSV by {worst_q} rad"
    );
    let last = rows.last().unwrap();
    for j in 0..6 {
        let q = last[col(&format!("q{}_rad", j + 1))];
        assert!((q - ROWS[3][j + 1]).abs() < 1e-3, "joint {}: {q}", j + 1);
    }
}

#[test]
fn goto_ends_at_the_target_and_hold_stays() {
    let out_dir = tmp("experiment_goto_out");
    let out = experiment(&[
        "--goto",
        "0.5,-0.3,0.2,0,0.4,-0.6",
        "--move-time",
        "2",
        "--duration",
        "3",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (header, rows) = read_run_csv(&out_dir);
    let last = rows.last().unwrap();
    for (j, want) in [0.5, -0.3, 0.2, 0.0, 0.4, -0.6].iter().enumerate() {
        let q = last[header
            .iter()
            .position(|h| *h == format!("q{}_rad", j + 1))
            .unwrap()];
        assert!((q - want).abs() < 1e-3, "joint {}: {q} vs {want}", j + 1);
    }
    let out_dir = tmp("experiment_hold_out");
    let out = experiment(&[
        "--hold",
        "--duration",
        "1",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (header, rows) = read_run_csv(&out_dir);
    for row in &rows {
        for j in 0..6 {
            let q_d = row[header
                .iter()
                .position(|h| *h == format!("q_d{}_rad", j + 1))
                .unwrap()];
            assert_eq!(q_d, 0.0, "hold moved joint {}", j + 1);
        }
    }
}

#[test]
fn motions_beyond_a_limit_are_refused_before_the_run() {
    let refused = |args: &[&str], expected: &[&str]| {
        let out_dir = tmp("experiment_refused_out");
        let mut all = args.to_vec();
        all.extend(["--out", out_dir.to_str().unwrap()]);
        let out = experiment(&all);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            out.stdout.is_empty(),
            "{args:?} ran: {}",
            String::from_utf8_lossy(&out.stdout)
        );
        assert!(!out_dir.exists(), "{args:?}: wrote {}", out_dir.display());
        for e in expected {
            assert!(err.contains(e), "{args:?}: {e:?} not in {err}");
        }
    };
    // 0.6 rad in 0.2 s: more torque than joint 2's 48.048 N·m (the bundled record's limit).
    refused(
        &[
            "--goto",
            "0.5,-0.3,0.2,0,0.4,-0.6",
            "--move-time",
            "0.2",
            "--duration",
            "1",
        ],
        &[
            "assembly II: refusing the motion",
            "joint 2 torque",
            "torque limit 48.0480",
            "serial 1002",
        ],
    );
    // 0.5 rad in 0.1 s on joint 1: beyond its π/2 rad/s velocity limit, named by row.
    let fast = tmp("experiment_motion_fast.csv");
    std::fs::write(
        &fast,
        "0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n1.1,0.5,0,0,0,0,0\n3,0.5,0,0,0,0,0\n",
    )
    .unwrap();
    refused(
        &["--trajectory", fast.to_str().unwrap(), "--duration", "1"],
        &["row ", "joint 1 velocity", "velocity limit 1.5708"],
    );
    refused(
        &["--goto", "0.1,0.2", "--duration", "1"],
        &["--goto has 2 joint values, the arm has 6"],
    );
    // The figures run the paper's trajectory only.
    let out = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["experiment", "--figure", "6", "--hold", "--duration", "0.1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--figure runs the paper's trajectory"));
}
