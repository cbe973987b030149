//! Issue 13 items 5, 7, 8, 9 through the real `modrob` binary and the clap definition:
//! absurd-but-finite records refused, every numeric flag range-checked, a closed stdout ends a
//! command quietly, every file read bounded, names printable.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use clap::CommandFactory;
use clap::error::ErrorKind;
use modrob::cli::Cli;

fn data_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/modules/schunk-lwa4p.toml")
}

fn lwa4p() -> String {
    std::fs::read_to_string(data_path()).unwrap()
}

fn edited(old: &str, new: &str) -> String {
    let text = lwa4p();
    assert!(text.contains(old), "{old:?} not in the data file");
    text.replacen(old, new, 1)
}

fn modrob(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(args)
        .output()
        .unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("cli_hostile");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

// ---------------------------------------------------------------------------------------------
// Item 7: every numeric flag of every subcommand is range-checked at parse time.

/// Flags whose range is their whole integer type (any seed, any serial).
const WHOLE_TYPE: &[&str] = &["seed", "plant_seed", "order"];

/// Flags that take negative values (joint positions), bounded on both sides.
const SIGNED: &[&str] = &["goto"];

/// Every (subcommand path, arg) of the command tree that takes a value.
fn leaf_args(cmd: &clap::Command, path: Vec<String>, out: &mut Vec<(Vec<String>, clap::Arg)>) {
    let subs: Vec<&clap::Command> = cmd.get_subcommands().collect();
    if subs.is_empty() {
        for a in cmd.get_arguments() {
            if a.get_action().takes_values() && a.get_id() != "help" && a.get_id() != "version" {
                out.push((path.clone(), a.clone()));
            }
        }
    }
    for s in subs {
        let mut p = path.clone();
        p.push(s.get_name().to_string());
        leaf_args(s, p, out);
    }
}

/// Parse `modrob PATH --flag=VALUE` (or `PATH VALUE` for a positional): `Err(message)` when the
/// value itself is refused, `Ok(())` when it passed its parser (other errors such as missing
/// required arguments come after value parsing and are not about this value).
fn parse_value(path: &[String], arg: &clap::Arg, value: &str) -> Result<(), String> {
    let mut argv: Vec<String> = vec!["modrob".into()];
    argv.extend(path.iter().cloned());
    match arg.get_long() {
        Some(long) => argv.push(format!("--{long}={value}")),
        None => argv.push(value.into()),
    }
    match Cli::command().try_get_matches_from(&argv) {
        Ok(_) => Ok(()),
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::ValueValidation | ErrorKind::InvalidValue
            ) =>
        {
            Err(e.render().to_string())
        }
        Err(_) => Ok(()),
    }
}

#[test]
fn every_numeric_flag_refuses_nan_infinity_and_out_of_range_values() {
    let mut args = Vec::new();
    leaf_args(&Cli::command(), Vec::new(), &mut args);
    let mut numeric = Vec::new();
    for (path, arg) in &args {
        if !arg.get_possible_values().is_empty() {
            continue; // enumerations
        }
        // Numeric: a plain number passes, a word does not.
        let numeric_ok = ["1", "0.5", "2"]
            .iter()
            .any(|v| parse_value(path, arg, v).is_ok());
        if !(numeric_ok && parse_value(path, arg, "abc").is_err()) {
            continue;
        }
        let id = arg.get_id().as_str().to_string();
        let flag = arg
            .get_long()
            .map(|l| format!("--{l}"))
            .unwrap_or(id.clone());
        numeric.push(format!("{} {flag}", path.join(" ")));
        let whole_type = WHOLE_TYPE.contains(&id.as_str());
        let mut bad = vec!["nan", "NaN", "inf", "-inf", "1e300", "-1e300"];
        if !whole_type {
            // An upper bound exists below u64::MAX, and no flag but the signed ones takes a
            // negative value (those have a lower bound above -1e300).
            bad.push("18446744073709551615");
            if !SIGNED.contains(&id.as_str()) {
                bad.push("-1");
            }
        }
        for v in bad {
            match parse_value(path, arg, v) {
                Ok(()) => panic!("modrob {} {flag}={v} was accepted", path.join(" ")),
                Err(msg) => {
                    assert!(!msg.contains("panicked"), "{msg}");
                    assert!(
                        msg.contains(&flag),
                        "{flag}={v}: message does not name the flag: {msg}"
                    );
                    if !whole_type {
                        assert!(
                            msg.contains("range"),
                            "{flag}={v}: message does not give the range: {msg}"
                        );
                    }
                }
            }
        }
    }
    // The walk found the flags of the issue (so it cannot pass by finding nothing).
    for must in [
        "bus --rate",
        "bus --duration",
        "commission --watch-for",
        "sim --duration",
        "control --duration",
        "experiment --duration",
        "demo --duration",
        "bench loop --rate",
        "control --goto",
        "control --omega-n",
    ] {
        assert!(
            numeric.iter().any(|n| n == must),
            "{must} not found in {numeric:#?}"
        );
    }
}

#[test]
fn the_issue_s_command_lines_are_refused_with_the_flag_and_its_range() {
    let modules = data_path().display().to_string();
    let file = format!("{modules}#I");
    let sim_bus = format!("sim:{file}");
    let plant = format!("sim-plant:{file}");
    let cases: Vec<Vec<&str>> = vec![
        vec![
            "sim",
            "--modules",
            &modules,
            "--assembly",
            "I",
            "--duration",
            "1e300",
        ],
        vec![
            "sim",
            "--modules",
            &modules,
            "--assembly",
            "I",
            "--duration",
            "nan",
        ],
        vec![
            "commission",
            "--bus",
            &sim_bus,
            "--watch",
            "--watch-for",
            "1e300",
        ],
        vec![
            "commission",
            "--bus",
            &sim_bus,
            "--watch",
            "--watch-for",
            "nan",
        ],
        vec![
            "bus",
            "--arm",
            "hostile-rate",
            "--bus",
            &plant,
            "--rate",
            "1000000000",
        ],
        vec![
            "bus",
            "--arm",
            "hostile-dur",
            "--bus",
            &plant,
            "--duration",
            "nan",
        ],
        vec![
            "experiment",
            "--assembly",
            "I",
            "--controller",
            "id",
            "--duration",
            "inf",
        ],
    ];
    for args in cases {
        let t0 = Instant::now();
        let out = modrob(&args);
        let err = stderr(&out);
        let flag = args[args.len() - 2];
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(
            err.contains(flag) && err.contains("out of range"),
            "{args:?}: {err}"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{args:?} took {:?}",
            t0.elapsed()
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Item 7: a closed stdout ends the command quietly.

/// Runs `modrob args` with a stdout pipe whose read end is closed before the command writes.
fn with_closed_stdout(args: &[&str]) -> (std::process::ExitStatus, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader goes away at once, like `| head -c 0`
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    (child.wait().unwrap(), err)
}

#[test]
fn a_closed_stdout_ends_one_shot_commands_quietly_like_ls_head() {
    use std::os::unix::process::ExitStatusExt;
    let urdf = tmp("closed.urdf");
    let _ = urdf;
    for args in [
        vec!["model", "--assembly", "I", "--json"],
        vec!["model", "--assembly", "I"],
        vec!["urdf", "--assembly", "I"],
        vec![
            "eds",
            "--modules",
            data_path().to_str().unwrap(),
            "--module",
            "PB1.1",
        ],
        vec!["record", "check", data_path().to_str().unwrap()],
    ] {
        let (status, err) = with_closed_stdout(&args);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(err.is_empty(), "{args:?}: stderr not quiet: {err}");
        // Like `ls | head`: ended by SIGPIPE (a shell reports 141), or a normal success.
        assert!(
            status.success() || status.signal() == Some(libc::SIGPIPE),
            "{args:?}: {status:?}"
        );
    }
}

#[test]
fn a_closed_stdout_does_not_stop_the_long_running_sim() {
    let path = data_path();
    let modules = path.to_str().unwrap();
    let (status, err) = with_closed_stdout(&[
        "sim",
        "--modules",
        modules,
        "--assembly",
        "I",
        "--duration",
        "0.2",
    ]);
    assert!(!err.contains("panicked"), "{err}");
    assert!(status.success(), "{status:?}: {err}");
}

/// The bus process with its stderr (its log) closed at once, as in `modrob bus … 2>&1 | head -c 0`:
/// it runs its cycles and ends normally with its summary on stdout instead of panicking on the
/// first log line ("failed printing to stderr") half-way through.
#[test]
fn a_closed_stderr_does_not_stop_the_long_running_bus() {
    let path = data_path();
    let spec = format!("sim-plant:{}#II", path.display());
    let arm = format!("closed-stderr-{}", std::process::id());
    let mut child = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args([
            "bus",
            "--arm",
            &arm,
            "--bus",
            &spec,
            "--rate",
            "250",
            "--duration",
            "0.3",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stderr.take()); // the log's reader goes away at once
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}: {out}");
    assert!(out.contains("\"summary\""), "{out}");
}

// ---------------------------------------------------------------------------------------------
// Item 8: bounded reads.

#[test]
fn record_files_are_read_up_to_the_maximum_record_size() {
    let limit = protocol::record::MAX_ENCODED_LEN;
    let long = tmp("long.bin");
    std::fs::write(&long, vec![0x01u8; limit + 1]).unwrap();
    let out = modrob(&["record", "decode", long.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&format!("longer than {limit} bytes")), "{err}");
    assert!(err.contains("long.bin"), "{err}");
    // Exactly the limit is read and decoded (a decode error, not the size refusal).
    let max = tmp("max.bin");
    std::fs::write(&max, vec![0x01u8; limit]).unwrap();
    let out = modrob(&["record", "decode", max.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("longer than"), "{err}");
}

#[test]
fn endless_files_are_refused_at_once() {
    let cm = modrob_records::input::MAX_CHARACTERIZATION_BYTES;
    let js = modrob_records::input::MAX_JSON_BYTES;
    let rec = protocol::record::MAX_ENCODED_LEN;
    for (args, limit) in [
        (vec!["record", "check", "/dev/zero"], cm as usize),
        (vec!["record", "decode", "/dev/zero"], rec),
        (
            vec!["model", "--modules", "/dev/zero", "--assembly", "I"],
            cm as usize,
        ),
        (
            vec!["dynamics", "--assembly", "I", "--states", "/dev/zero"],
            js as usize,
        ),
    ] {
        let t0 = Instant::now();
        let out = modrob(&args);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains(&format!("longer than {limit} bytes")),
            "{args:?}: {err}"
        );
        // Typically well under a second; the bound only says "does not read forever".
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{args:?}: {:?}",
            t0.elapsed()
        );
    }
}

#[test]
fn a_characterization_file_one_byte_over_the_limit_is_refused() {
    let limit = modrob_records::input::MAX_CHARACTERIZATION_BYTES as usize;
    let mut text = lwa4p();
    text.push('#');
    while text.len() < limit + 1 {
        text.push(' ');
    }
    let path = tmp("big.toml");
    std::fs::write(&path, &text).unwrap();
    let out = modrob(&["record", "check", path.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("longer than {limit} bytes")) && err.contains("big.toml"),
        "{err}"
    );
    // One byte less is the bundled file plus a comment: valid.
    text.pop();
    std::fs::write(&path, &text).unwrap();
    let out = modrob(&["record", "check", path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
}

// ---------------------------------------------------------------------------------------------
// Item 5: absurd records refused by `record check` and `record encode`; `[plausibility]`.

fn check_refuses(name: &str, text: &str, expected: &[&str]) {
    let path = tmp(name);
    std::fs::write(&path, text).unwrap();
    let out = modrob(&["record", "check", path.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{name}: {err}");
    for e in expected {
        assert!(err.contains(e), "{name}: {e:?} not in:\n{err}");
    }
    // `record encode` of the module refuses too, and writes nothing.
    let bin = tmp(&format!("{name}.bin"));
    let _ = std::fs::remove_file(&bin);
    let module = expected[0]
        .strip_prefix("module ")
        .and_then(|m| m.split(' ').next())
        .unwrap_or("L1");
    let out = modrob(&[
        "record",
        "encode",
        path.to_str().unwrap(),
        "--module",
        module,
        "-o",
        bin.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{name}: encode: {}",
        stderr(&out)
    );
    assert!(!bin.exists(), "{name}: encode wrote {}", bin.display());
    // And no model is synthesized from it.
    let out = modrob(&[
        "model",
        "--modules",
        path.to_str().unwrap(),
        "--assembly",
        "I",
    ]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{name}: model: {}",
        stderr(&out)
    );
}

#[test]
fn absurd_but_finite_records_are_refused_naming_serial_and_field() {
    check_refuses(
        "huge_a",
        &edited("a = 0.35", "a = 3e38"),
        &["module L1 (serial 1007): link.a: implausible", "10 m"],
    );
    check_refuses(
        "heavy",
        &edited("mass = 1.62", "mass = 5000.0"),
        &["module L1 (serial 1007): link.mass: implausible", "1000 kg"],
    );
    check_refuses(
        "long",
        &edited("p = -0.1999", "p = -20.0"),
        &["module L2 (serial 1008): link.p: implausible"],
    );
    check_refuses(
        "gear",
        &edited("gear_ratio = 160.0", "gear_ratio = 1e7"),
        &["module PB1.1 (serial 1001): joint.gear_ratio: implausible"],
    );
}

#[test]
fn the_file_can_tighten_the_plausible_ranges_but_not_widen_them() {
    let tight = format!("[plausibility]\nmax_length_m = 0.3\n\n{}", lwa4p());
    check_refuses(
        "tight",
        &tight,
        &["module L1 (serial 1007): link.a: implausible", "0.3 m"],
    );
    let wide = format!("[plausibility]\nmax_mass_kg = 5000.0\n\n{}", lwa4p());
    let path = tmp("wide.toml");
    std::fs::write(&path, wide).unwrap();
    let out = modrob(&["record", "check", path.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("plausibility.max_mass_kg") && err.contains("only tighten"),
        "{err}"
    );
    let ok = format!(
        "[plausibility]\nmax_length_m = 1.0\nmax_mass_kg = 10.0\n\n{}",
        lwa4p()
    );
    let path = tmp("ok.toml");
    std::fs::write(&path, ok).unwrap();
    let out = modrob(&["record", "check", path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
}

// ---------------------------------------------------------------------------------------------
// Item 9: names are printable text; what is printed is escaped.

#[test]
fn names_with_escape_or_newline_are_refused_with_the_byte_offset() {
    for (name, new, offset) in [
        ("esc", "name = \"L\\u001b[2J1\"", 1),
        ("newline", "name = \"L1\\n\"", 2),
        ("bidi", "name = \"L\\u202e1\"", 1),
    ] {
        let text = edited("name = \"L1\"", new);
        let path = tmp(&format!("name_{name}.toml"));
        std::fs::write(&path, text).unwrap();
        let out = modrob(&["record", "check", path.to_str().unwrap()]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{name}: {err}");
        assert!(err.contains("(serial 1007): name:"), "{name}: {err}");
        assert!(
            err.contains(&format!("byte offset {offset}")),
            "{name}: {err}"
        );
        // Nothing raw reaches the terminal.
        assert!(!out.stderr.contains(&0x1b), "{name}: raw ESC in {err:?}");
        assert!(
            !err.contains('\u{202e}'),
            "{name}: raw bidi override in {err:?}"
        );
    }
}

#[test]
fn a_record_with_a_hostile_name_is_printed_escaped_by_decode() {
    let recs = modrob_records::characterization::load_assembly(&data_path(), "I").unwrap();
    let mut rec = recs[2].clone();
    rec.name = protocol::record::ModuleName::try_from("L\u{1b}]0;x\u{7}1").unwrap();
    let mut buf = [0u8; protocol::record::MAX_ENCODED_LEN];
    let n = protocol::record::encode(&rec, &mut buf).unwrap();
    let path = tmp("hostile_name.bin");
    std::fs::write(&path, &buf[..n]).unwrap();
    for json in [false, true] {
        let mut args = vec!["record", "decode", path.to_str().unwrap()];
        if json {
            args.push("--json");
        }
        let out = modrob(&args);
        assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
        for stream in [&out.stdout, &out.stderr] {
            assert!(
                !stream.iter().any(|&b| b == 0x1b || b == 0x07),
                "json {json}: raw control bytes in {:?}",
                String::from_utf8_lossy(stream)
            );
        }
        assert!(stderr(&out).contains("name: name contains the non-printable character"));
    }
}
