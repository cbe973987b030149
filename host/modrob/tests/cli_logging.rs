//! Logging and progress (issue 16 item 1): `-v`/`-vv`/`RUST_LOG` log to stderr through
//! `tracing`, stdout stays the command's output (JSON parses the same with logging on), the
//! default prints nothing new, and progress bars appear only on a terminal — never on a piped
//! stderr.

use std::process::{Command, Output};

fn modrob(args: &[&str], rust_log: Option<&str>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_modrob"));
    c.args(args).env_remove("RUST_LOG");
    if let Some(l) = rust_log {
        c.env("RUST_LOG", l);
    }
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn json(out: &Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON document ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// The commissioning report without its wall-clock figures (they differ run to run).
fn without_wall_times(mut v: serde_json::Value) -> serde_json::Value {
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(m) => {
                m.retain(|k, _| !(k.contains("wall") || k.contains("cpu")));
                m.values_mut().for_each(strip);
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut v);
    v
}

#[test]
fn logs_go_to_stderr_and_stdout_parses_the_same() {
    let args = ["commission", "--bus", "sim:#I", "--json"];
    let quiet = modrob(&args, None);
    assert!(
        quiet.stderr.is_empty(),
        "default level printed: {}",
        String::from_utf8_lossy(&quiet.stderr)
    );
    let reference = without_wall_times(json(&quiet));
    for (flags, env) in [
        (vec!["-v"], None),
        (vec!["-vv"], None),
        (vec![], Some("debug")),
    ] {
        let mut a: Vec<&str> = flags.clone();
        a.extend(args);
        let out = modrob(&a, env);
        assert_eq!(
            without_wall_times(json(&out)),
            reference,
            "{flags:?} {env:?}"
        );
        let err = String::from_utf8_lossy(&out.stderr);
        // The phases with their bus time, at info and above.
        for phase in ["reset", "addressing", "upload", "configure"] {
            assert!(
                err.contains(&format!("phase done phase=\"{phase}\"")),
                "{flags:?} {env:?}: no {phase} phase in {err}"
            );
        }
        assert!(err.contains("commissioning: done modules=9"), "{err}");
        // Per-module uploads (node, serial) only at debug.
        let debug = flags == ["-vv"] || env == Some("debug");
        assert_eq!(
            err.contains("record uploaded node=1 serial=1001"),
            debug,
            "{flags:?} {env:?}: {err}"
        );
    }
    // -q: nothing, even with RUST_LOG set.
    let mut a = vec!["-q"];
    a.extend(args);
    let out = modrob(&a, Some("debug"));
    assert!(
        out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn experiment_json_parses_with_logging_on() {
    let args = [
        "experiment",
        "--assembly",
        "I",
        "--controller",
        "id",
        "--duration",
        "0.5",
        "--commission",
        "--json",
    ];
    let plain = json(&modrob(&args, None));
    let mut a = vec!["-vv"];
    a.extend(args);
    let logged = modrob(&a, None);
    let err = String::from_utf8_lossy(&logged.stderr);
    assert!(err.contains("commissioning: done"), "{err}");
    let v = json(&logged);
    assert_eq!(v["rms_error_mrad"], plain["rms_error_mrad"]);
    assert_eq!(v["max_torque_nm"], plain["max_torque_nm"]);
}

/// Bytes a progress bar draws with: carriage return, and the ANSI escape of cursor movement.
fn has_progress_bytes(b: &[u8]) -> bool {
    b.contains(&b'\r') || b.windows(2).any(|w| w == b"\x1b[")
}

#[test]
fn piped_stderr_gets_no_progress() {
    // 3 s of simulated time, a few 100 ms of work: long enough for several redraws.
    let out = modrob(
        &[
            "experiment",
            "--assembly",
            "I",
            "--controller",
            "pbafc",
            "--stack",
            "full",
            "--duration",
            "3",
        ],
        None,
    );
    assert!(
        !has_progress_bytes(&out.stderr) && out.stderr.is_empty(),
        "piped stderr got: {:?}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!has_progress_bytes(&out.stdout));
}

#[test]
fn a_terminal_gets_progress_and_q_silences_it() {
    // util-linux `script` gives the command a pseudo-terminal; its output is the terminal's.
    let bin = env!("CARGO_BIN_EXE_modrob");
    let run = |extra: &str| {
        let cmd = format!(
            "{bin} {extra} experiment --assembly I --controller pbafc --stack full --duration 3 >/dev/null"
        );
        let out = Command::new("script")
            .args(["-qec", &cmd, "/dev/null"])
            .env_remove("RUST_LOG")
            .output()
            .expect("script (util-linux) runs the command on a pseudo-terminal");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    let tty = run("");
    let text = String::from_utf8_lossy(&tty);
    assert!(
        text.contains("of simulated time") && has_progress_bytes(&tty),
        "no progress bar on the terminal: {text:?}"
    );
    let quiet = run("-q");
    assert!(
        !String::from_utf8_lossy(&quiet).contains("of simulated time"),
        "-q drew a bar: {:?}",
        String::from_utf8_lossy(&quiet)
    );
}
