//! `modrob config example | modrob config check -`, and a configuration file read by `bus`:
//! flag > file > default, and bad files refused naming file, line and key.

use std::io::Write as _;
use std::process::{Command, Output, Stdio};

fn modrob(args: &[&str], stdin: Option<&str>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut input = c.stdin.take().unwrap();
    if let Some(s) = stdin {
        input.write_all(s.as_bytes()).unwrap();
    }
    drop(input);
    c.wait_with_output().unwrap()
}

fn text(o: &[u8]) -> String {
    String::from_utf8_lossy(o).to_string()
}

#[test]
fn the_example_round_trips_through_check() {
    let ex = modrob(&["config", "example"], None);
    assert!(ex.status.success());
    let example = text(&ex.stdout);
    let checked = modrob(&["config", "check", "-"], Some(&example));
    assert!(checked.status.success(), "{}", text(&checked.stderr));
    // The effective configuration is the example's: same keys, same values.
    let a: toml::Table = toml::from_str(&example).unwrap();
    let b: toml::Table = toml::from_str(&text(&checked.stdout)).unwrap();
    assert_eq!(a, b);
    // Every key the example leaves commented out (no default) is accepted with its example
    // value, and then set.
    let uncommented: String = example
        .lines()
        .map(|l| {
            let is_key = l.starts_with('#')
                && l[1..].split_once(" = ").is_some_and(|(k, _)| {
                    !k.is_empty() && k.chars().all(|c| c.is_ascii_lowercase() || c == '_')
                });
            if is_key { &l[1..] } else { l }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let all = modrob(&["config", "check", "-"], Some(&uncommented));
    assert!(all.status.success(), "{}\n{uncommented}", text(&all.stderr));
    let out = text(&all.stdout);
    assert!(out.contains("(40 of 40 keys set)"), "{out}");
    assert!(!out.contains("# default"), "{out}");
}

#[test]
fn bad_files_name_file_line_and_key() {
    let o = modrob(
        &["config", "check", "-"],
        Some("[arm]\nname = \"a\"\n[timeouts]\nhost_heartbeat_ms = 70000\n"),
    );
    assert_eq!(o.status.code(), Some(1));
    let e = text(&o.stderr);
    assert!(
        e.contains("-:4:21: timeouts.host_heartbeat_ms = 70000: ") && e.contains("65535"),
        "{e}"
    );
    let dir = std::env::temp_dir().join(format!("modrob-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("lab.toml");
    std::fs::write(&f, "[arm]\nname = \"a\"\n\n[bus]\naddres = \"sim:#I\"\n").unwrap();
    let o = modrob(&["bus", "--config", f.to_str().unwrap()], None);
    assert_eq!(o.status.code(), Some(2));
    let e = text(&o.stderr);
    assert!(
        e.contains("lab.toml:5:1: unknown field `addres`, expected one of `address`"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The rate a `bus` run of 0.2 s used, from its summary line.
fn bus_rate(file: &str, flags: &[&str]) -> u64 {
    let dir = std::env::temp_dir().join(format!("modrob-config-p-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("arm.toml");
    std::fs::write(&f, file).unwrap();
    let mut args = vec!["bus", "--config", f.to_str().unwrap(), "--duration", "0.2"];
    args.extend(flags);
    let o = modrob(&args, None);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    let line = out.lines().find(|l| l.contains("\"summary\"")).unwrap();
    let v: serde_json::Value = serde_json::from_str(line).unwrap();
    v["summary"]["rate_hz"].as_u64().unwrap()
}

#[test]
fn a_flag_wins_over_the_file_which_wins_over_the_default() {
    let m = modrob_records::default_modules().display().to_string();
    let arm = format!("cfg{}", std::process::id());
    let base = format!("[arm]\nname = \"{arm}\"\n[bus]\naddress = \"sim-plant:{m}#I\"\n");
    assert_eq!(bus_rate(&base, &[]), 1000, "default");
    let with_rate = format!("{base}rate_hz = 500\n");
    assert_eq!(bus_rate(&with_rate, &[]), 500, "file");
    assert_eq!(bus_rate(&with_rate, &["--rate", "200"]), 200, "flag");
    assert_eq!(bus_rate(&with_rate, &["--rate=250"]), 250, "flag=");
}

#[test]
fn the_example_arm_file_in_the_repository_checks() {
    let f = concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/arm.toml");
    let o = modrob(&["config", "check", f], None);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    assert!(out.contains("name = \"lab1\""), "{out}");
}

#[test]
fn an_inherited_journal_stream_that_is_not_stderr_is_ignored() {
    let o = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["-v", "commission", "--bus", "sim:#I"])
        .env("JOURNAL_STREAM", "1:1")
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(o.status.success());
    let err = text(&o.stderr);
    assert!(err.contains("commissioning: phase done"), "{err}");
    assert!(!err.lines().any(|l| l.starts_with("<6>")), "{err}");
}

/// Paths in the file resolve from the file's directory, not the working directory: a `bus`
/// run started elsewhere finds the `sim:` address's FILE and `bus.known` next to the file, and
/// `config check` prints them resolved.
#[test]
fn paths_in_the_file_resolve_from_its_directory() {
    let dir = std::env::temp_dir().join(format!("modrob-config-dir-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let etc = dir.join("etc");
    let elsewhere = dir.join("elsewhere");
    std::fs::create_dir_all(&etc).unwrap();
    std::fs::create_dir_all(&elsewhere).unwrap();
    std::fs::write(etc.join("modules.toml"), modrob_records::BUNDLED_LWA4P_TOML).unwrap();
    let arm = format!("cfgdir{}", std::process::id());
    let f = etc.join("arm.toml");
    std::fs::write(
        &f,
        format!(
            "[arm]\nname = \"{arm}\"\n[bus]\naddress = \"sim:modules.toml#I\"\nknown = \"modules.toml#I\"\n\
             rate_hz = 250\n[recording]\nfile = \"runs/lab.mcap\"\n"
        ),
    )
    .unwrap();
    let check = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["config", "check"])
        .arg(&f)
        .current_dir(&elsewhere)
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", text(&check.stderr));
    let out = text(&check.stdout);
    let e = etc.display();
    for line in [
        format!("address = \"sim:{e}/modules.toml#I\""),
        format!("known = \"{e}/modules.toml#I\""),
        format!("file = \"{e}/runs/lab.mcap\""),
    ] {
        assert!(out.contains(&line), "{line} not in {out}");
    }
    // The bus run without the recording (its own test elsewhere).
    let g = etc.join("bus.toml");
    let text_of = std::fs::read_to_string(&f).unwrap();
    std::fs::write(&g, text_of.split("[recording]").next().unwrap()).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["bus", "--config"])
        .arg(&g)
        .args(["--duration", "0.2"])
        .current_dir(&elsewhere)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    assert!(
        out.lines()
            .any(|l| l.contains("\"commissioned\"") && l.contains("\"modules\":9")),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
