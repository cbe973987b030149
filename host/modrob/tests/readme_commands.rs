//! The README's commands run as written with a copied binary, from any working directory.
//!
//! The `modrob` binary under test is copied into a temporary `bin/` directory (so nothing it
//! finds can come from the build tree next to it) and every command of README.md's `sh` code
//! blocks runs with `sh -c` in another temporary directory, with that `bin/` first on `PATH`,
//! in README order (later commands may use the files earlier ones wrote). Each must exit 0; a
//! command that writes files (`-o FILE`, `> FILE`) must leave them non-empty, any other must
//! print something. A new command in the README is covered without touching this test.
//!
//! Not run, and listed on stderr: lines that are not `modrob` commands (`cargo build`,
//! `probe-rs`, `apt-get`, …), commands that need a running peer (a background `&`, a
//! `socketcand:` / `socketcan:` bus, `--socketcand`, the `--arm` processes of the real-time
//! loop), and — when the firmware's `thumbv7em-none-eabihf` release build is absent — the
//! commands that read its ELF files, and the commands that read what those would have written.
//! `cargo run … --bin modrob -- ARGS` runs as `modrob ARGS`; `mkdir` lines run as written.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Longest any one README command may take (debug build on a loaded 2-core machine).
const COMMAND_TIMEOUT: Duration = Duration::from_secs(300);

/// The firmware ELF files the README's firmware commands read, relative to the repository root.
const FIRMWARE_ELFS: [&str; 2] = [
    "target/thumbv7em-none-eabihf/release/firmware",
    "target/thumbv7em-none-eabihf/release/bootloader",
];

/// One line of a `sh` code block: its README line number and text without the comment.
#[derive(Clone, Debug, PartialEq)]
struct Line {
    number: usize,
    text: String,
}

/// The text of `line` without a trailing `# comment` (a `#` at the start or after a blank,
/// outside quotes: `sim:#I` and `FILE.toml#PB1.1` keep theirs).
fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    let mut prev = ' ';
    for (i, c) in line.char_indices() {
        match quote {
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None if c == '\'' || c == '"' => quote = Some(c),
            None if c == '#' && prev.is_whitespace() => return line[..i].trim_end(),
            None => {}
        }
        prev = c;
    }
    line.trim_end()
}

/// Every non-empty line of README.md's `sh` / `bash` / `shell` code blocks.
fn shell_lines(readme: &str) -> Vec<Line> {
    let mut out = Vec::new();
    let mut in_shell: Option<bool> = None;
    for (k, raw) in readme.lines().enumerate() {
        let t = raw.trim_start();
        if let Some(info) = t.strip_prefix("```") {
            in_shell = match in_shell {
                Some(_) => None,
                None => Some(matches!(info.trim(), "sh" | "bash" | "shell")),
            };
            continue;
        }
        if in_shell == Some(true) {
            let text = strip_comment(raw).trim().to_string();
            if !text.is_empty() {
                out.push(Line {
                    number: k + 1,
                    text,
                });
            }
        }
    }
    out
}

/// What to do with one line.
#[derive(Debug, PartialEq)]
enum Plan {
    /// Run this shell command.
    Run(String),
    /// A setup command (`mkdir`), run without output checks.
    Setup(String),
    /// Not run, for this reason.
    Skip(&'static str),
}

fn plan(text: &str) -> Plan {
    let text = match text.split_once(" --bin modrob -- ") {
        Some((cargo, args)) if cargo.starts_with("cargo run") => format!("modrob {args}"),
        _ => text.to_string(),
    };
    let first = text.split_whitespace().next().unwrap_or("");
    if first == "mkdir" {
        return Plan::Setup(text);
    }
    let is_modrob = first == "modrob" || text.contains("| modrob ");
    if !is_modrob {
        return Plan::Skip("not a modrob command");
    }
    if text.ends_with('&') {
        return Plan::Skip("runs in the background for a peer");
    }
    if ["socketcand:", "socketcan:", "--socketcand", "--arm "]
        .iter()
        .any(|p| text.contains(p))
    {
        return Plan::Skip(
            "needs a running peer (socketcand server, CAN interface or bus process)",
        );
    }
    Plan::Run(text)
}

/// The files `cmd` writes: the argument of `-o` / `--output` and of a `>` redirection.
fn outputs(cmd: &str) -> Vec<String> {
    let words: Vec<&str> = cmd.split_whitespace().collect();
    let mut out = Vec::new();
    for w in words.windows(2) {
        if matches!(w[0], "-o" | "--output" | ">") {
            out.push(w[1].to_string());
        }
    }
    out
}

/// The build's target directory: the test binary's `modrob` is `TARGET/PROFILE/modrob`.
fn target_dir() -> Option<PathBuf> {
    Path::new(env!("CARGO_BIN_EXE_modrob"))
        .parent()?
        .parent()
        .map(Path::to_path_buf)
}

fn fresh_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("modrob-readme-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `cmd` with `sh -c` in `dir`, `bin` first on `PATH`; (status success, stdout, stderr).
fn run_shell(cmd: &str, dir: &Path, bin: &Path) -> (bool, String, String) {
    let path = match std::env::var_os("PATH") {
        Some(p) => {
            let mut v = vec![bin.to_path_buf()];
            v.extend(std::env::split_paths(&p));
            std::env::join_paths(v).unwrap()
        }
        None => bin.as_os_str().to_owned(),
    };
    let out_file = dir.join(".stdout");
    let err_file = dir.join(".stderr");
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(cmd)
        .current_dir(dir)
        .env("PATH", path)
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_file).unwrap())
        .stderr(std::fs::File::create(&err_file).unwrap())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > COMMAND_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("README command `{cmd}` did not end within {COMMAND_TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let read =
        |p: &Path| String::from_utf8_lossy(&std::fs::read(p).unwrap_or_default()).into_owned();
    (status.success(), read(&out_file), read(&err_file))
}

#[test]
fn readme_commands_run_as_written_with_a_copied_binary() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let bin = fresh_dir("bin");
    let work = fresh_dir("work");
    std::fs::copy(env!("CARGO_BIN_EXE_modrob"), bin.join("modrob")).unwrap();

    // The firmware build, where the README's firmware commands expect it (relative to the
    // directory they run in), if it exists.
    let target = target_dir().unwrap();
    let mut have_firmware = true;
    for elf in FIRMWARE_ELFS {
        let rel = Path::new(elf).strip_prefix("target").unwrap();
        let src = target.join(rel);
        if src.is_file() {
            let dst = work.join(elf);
            std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
            std::fs::copy(&src, &dst).unwrap();
        } else {
            have_firmware = false;
        }
    }

    let mut ran = Vec::new();
    let mut skipped: Vec<(usize, String, String)> = Vec::new();
    // Files a skipped command would have written: commands reading them are skipped too.
    let mut missing: Vec<String> = Vec::new();
    for line in shell_lines(&readme) {
        let cmd = match plan(&line.text) {
            Plan::Skip(why) => {
                skipped.push((line.number, line.text.clone(), why.to_string()));
                continue;
            }
            Plan::Setup(cmd) => {
                let (ok, _, err) = run_shell(&cmd, &work, &bin);
                assert!(ok, "README.md:{}: `{cmd}` failed: {err}", line.number);
                continue;
            }
            Plan::Run(cmd) => cmd,
        };
        let needs_elf = FIRMWARE_ELFS.iter().any(|e| cmd.contains(e));
        let reads_missing = missing.iter().any(|m| {
            cmd.split_whitespace()
                .any(|w| w == m && !outputs(&cmd).contains(m))
        });
        if (needs_elf && !have_firmware) || reads_missing {
            let why = if reads_missing {
                "reads the output of a skipped command"
            } else {
                "needs the firmware build (cargo build -p firmware --release --target thumbv7em-none-eabihf)"
            };
            skipped.push((line.number, cmd.clone(), why.to_string()));
            missing.extend(outputs(&cmd));
            continue;
        }
        let t0 = Instant::now();
        let (ok, stdout, stderr) = run_shell(&cmd, &work, &bin);
        assert!(
            ok,
            "README.md:{}: `{cmd}` failed (run in {}, binary copied to {}):\nstdout:\n{stdout}\nstderr:\n{stderr}",
            line.number,
            work.display(),
            bin.display()
        );
        // Output: the files it writes (`-o`, `>`), else what it prints.
        let files = outputs(&cmd);
        if files.is_empty() {
            assert!(
                !stdout.trim().is_empty(),
                "README.md:{}: `{cmd}` printed nothing (stderr: {stderr})",
                line.number
            );
        }
        for f in &files {
            let len = std::fs::metadata(work.join(f))
                .map(|m| m.len())
                .unwrap_or(0);
            assert!(
                len > 0,
                "README.md:{}: `{cmd}` wrote nothing to {f}",
                line.number
            );
        }
        eprintln!(
            "ran  README.md:{}: {cmd} ({:.1} s)",
            line.number,
            t0.elapsed().as_secs_f64()
        );
        ran.push(cmd);
    }
    for (n, cmd, why) in &skipped {
        eprintln!("skip README.md:{n}: {cmd} — {why}");
    }
    // Every subcommand that can run alone has a README example that ran.
    for sub in [
        "record",
        "model",
        "dynamics",
        "urdf",
        "eds",
        "sim",
        "commission",
        "experiment",
        "demo",
        "bench",
    ] {
        assert!(
            ran.iter().any(|c| {
                let words: Vec<&str> = c.split_whitespace().collect();
                words.windows(2).any(|w| w[0] == "modrob" && w[1] == sub)
            }),
            "no README command of `modrob {sub}` ran (ran: {ran:#?})"
        );
    }
    let _ = std::fs::remove_dir_all(&bin);
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn readme_lines_are_parsed_and_classified() {
    let md = "text\n```sh\n# a comment\nmodrob commission --bus sim:#I   # bundled\n\
              cargo run --release -p modrob --bin modrob -- demo --out out/demo\n\
              modrob sim --assembly II --socketcand 127.0.0.1:29536 &\nprobe-rs download x\n```\n\
              ```python\nmodrob not shell\n```\n";
    let lines = shell_lines(md);
    let texts: Vec<&str> = lines.iter().map(|l| l.text.as_str()).collect();
    assert_eq!(
        texts,
        [
            "modrob commission --bus sim:#I",
            "cargo run --release -p modrob --bin modrob -- demo --out out/demo",
            "modrob sim --assembly II --socketcand 127.0.0.1:29536 &",
            "probe-rs download x",
        ]
    );
    assert_eq!(lines[0].number, 4);
    assert_eq!(
        plan(texts[0]),
        Plan::Run("modrob commission --bus sim:#I".into())
    );
    assert_eq!(
        plan(texts[1]),
        Plan::Run("modrob demo --out out/demo".into())
    );
    assert!(matches!(plan(texts[2]), Plan::Skip(_)));
    assert_eq!(plan(texts[3]), Plan::Skip("not a modrob command"));
    assert_eq!(
        outputs("modrob eds --module PB1.1 > pb11.eds"),
        ["pb11.eds".to_string()]
    );
    assert_eq!(
        strip_comment("echo '# not a comment' # but this"),
        "echo '# not a comment'"
    );
}
