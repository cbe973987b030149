//! `modrob record read|write|backup|restore` as a user runs them, between processes: `modrob sim
//! --socketcand … --node-ids stored` serves the simulated LWA-4P (assembly I), the commands talk
//! to it over socketcand, and python-canopen (the foreign peer, `tests/py/requirements.txt`)
//! reads back the record written. On the in-process simulated bus, `--sim-cut` cuts the module's
//! power during the write: the command fails naming node, serial and step, and the module serves
//! its old record after power-up. `modrob commission --trace` over socketcand writes the frames
//! the host saw.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

#[path = "support/procs.rs"]
mod procs;

fn modrob(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = modrob(args);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "modrob {args:?}\nstdout: {stdout}\nstderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// Runs and expects exit status 1; returns stderr.
fn fails(args: &[&str]) -> String {
    let out = modrob(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.code(),
        Some(1),
        "modrob {args:?} should fail\nstdout: {}\nstderr: {stderr}",
        String::from_utf8_lossy(&out.stdout)
    );
    stderr
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("modrob-recbus-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `text` with the first `viscous_friction = …` line replaced.
fn with_friction(text: &str, v: &str) -> String {
    let mut done = false;
    text.lines()
        .map(|l| {
            if !done && l.starts_with("viscous_friction = ") {
                done = true;
                format!("viscous_friction = {v}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

/// python-canopen 2.4.1 must be there (pip-installed on first use): a missing peer fails.
fn python_canopen() {
    let import = || {
        Command::new("python3")
            .args([
                "-c",
                "import canopen; assert canopen.__version__ == '2.4.1'",
            ])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !import() {
        let _ = Command::new("python3")
            .args(["-m", "pip", "install", "--quiet", "canopen==2.4.1"])
            .status();
    }
    assert!(
        import(),
        "python3 with canopen 2.4.1 is required (pip install -r tests/py/requirements.txt)"
    );
}

/// 0x2000 of `node` uploaded by python-canopen over socketcand (segmented), as bytes.
fn python_upload(port: u16, node: u8) -> Vec<u8> {
    let script = format!(
        "import canopen, sys\n\
         net = canopen.Network()\n\
         net.connect(interface='socketcand', channel='can0', host='127.0.0.1', port={port})\n\
         try:\n    \
             n = canopen.RemoteNode({node}, canopen.ObjectDictionary())\n    \
             net.add_node(n)\n    \
             sys.stdout.write(n.sdo.upload(0x2000, 0).hex())\n\
         finally:\n    \
             net.disconnect()\n"
    );
    let out = Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python-canopen upload failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let hex = String::from_utf8_lossy(&out.stdout);
    (0..hex.len() / 2)
        .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
        .collect()
}

#[test]
fn read_write_backup_restore_over_socketcand_and_python_canopen_reads_the_write() {
    let _s = procs::serial();
    python_canopen();
    let d = scratch("socketcand");
    let m = procs::modules();
    let (mut sim, port) = procs::sim_socketcand(&[
        "sim",
        "--modules",
        &m,
        "--assembly",
        "I",
        "--node-ids",
        "stored",
        "--no-plant",
        "--socketcand",
        "127.0.0.1:0",
        "--duration",
        "300",
    ]);
    let bus = format!("socketcand:127.0.0.1:{port}/can0");

    // Read one module to a file; `record check` accepts it; its bytes are the bundled record's.
    let n4 = d.join("n4.toml");
    let out = ok(&["record", "read", "--bus", &bus, "--node", "4", "-o", s(&n4)]);
    assert!(
        out.contains("node 4 (serial 1003): module PB2.1, 187 bytes"),
        "{out}"
    );
    ok(&["record", "check", s(&n4)]);
    let read_bin = d.join("read.bin");
    let bundled_bin = d.join("bundled.bin");
    ok(&[
        "record",
        "encode",
        s(&n4),
        "--module",
        "PB2.1",
        "-o",
        s(&read_bin),
    ]);
    ok(&[
        "record",
        "encode",
        "--module",
        "PB2.1",
        "-o",
        s(&bundled_bin),
    ]);
    assert_eq!(
        std::fs::read(&read_bin).unwrap(),
        std::fs::read(&bundled_bin).unwrap()
    );
    // Every module, printed.
    let all = ok(&["record", "read", "--bus", &bus]);
    assert_eq!(all.matches("[[module]]").count(), 9, "{all}");

    // Write a changed record; python-canopen reads exactly its bytes back.
    let n4new = d.join("n4new.toml");
    std::fs::write(
        &n4new,
        with_friction(&std::fs::read_to_string(&n4).unwrap(), "11.5"),
    )
    .unwrap();
    let new_bin = d.join("new.bin");
    ok(&[
        "record",
        "encode",
        s(&n4new),
        "--module",
        "PB2.1",
        "-o",
        s(&new_bin),
    ]);
    let new = std::fs::read(&new_bin).unwrap();
    assert_ne!(new, std::fs::read(&bundled_bin).unwrap());
    let spec = format!("{}#PB2.1", n4new.display());
    let out = ok(&["record", "write", "--bus", &bus, "--node", "4", &spec]);
    assert!(
        out.contains("node 4 (serial 1003): record of PB2.1 written, 187 bytes")
            && out.contains("read back identical, locked"),
        "{out}"
    );
    assert_eq!(
        python_upload(port, 4),
        new,
        "python-canopen reads the new record"
    );
    assert_eq!(
        python_upload(port, 5),
        std::fs::read(&{
            let p = d.join("pb22.bin");
            ok(&["record", "encode", "--module", "PB2.2", "-o", s(&p)]);
            p
        })
        .unwrap(),
        "node 5 unchanged"
    );

    // Another module's record is refused, the module keeps the new one.
    let e = fails(&["record", "write", "--bus", &bus, "--node", "4", "#PB2.2"]);
    assert!(
        e.contains("node 4 (serial 1003)")
            && e.contains("serial differs")
            && e.contains("nothing was written"),
        "{e}"
    );
    // An invalid file is refused before the bus is opened.
    let bad = d.join("bad.toml");
    std::fs::write(
        &bad,
        with_friction(&std::fs::read_to_string(&n4).unwrap(), "-3.0"),
    )
    .unwrap();
    let e = fails(&[
        "record",
        "write",
        "--bus",
        "socketcand:127.0.0.1:1/can0",
        "--node",
        "4",
        &format!("{}#PB2.1", bad.display()),
    ]);
    assert!(e.contains("joint.viscous_friction"), "{e}");

    // Backup: one file per module, named by serial, each accepted by `record check`.
    let bk = d.join("backup");
    let out = ok(&["record", "backup", "--bus", &bus, s(&bk)]);
    assert_eq!(out.lines().count(), 9, "{out}");
    let mut names: Vec<String> = std::fs::read_dir(&bk)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        (1001..=1009)
            .map(|s| format!("serial-{s}.toml"))
            .collect::<Vec<_>>()
    );
    let b1003 = bk.join("serial-1003.toml");
    ok(&["record", "check", s(&b1003)]);
    let b_bin = d.join("b1003.bin");
    ok(&[
        "record",
        "encode",
        s(&b1003),
        "--module",
        "PB2.1",
        "-o",
        s(&b_bin),
    ]);
    assert_eq!(std::fs::read(&b_bin).unwrap(), new);

    // Put the bundled record back, then restore the backup: node 4 serves the backed-up one.
    ok(&["record", "write", "--bus", &bus, "--node", "4", "#PB2.1"]);
    assert_eq!(python_upload(port, 4), std::fs::read(&bundled_bin).unwrap());
    // Refused whole: an unknown serial, then a missing one; nothing is written.
    let bk2 = d.join("backup2");
    std::fs::create_dir_all(&bk2).unwrap();
    for n in &names {
        std::fs::copy(bk.join(n), bk2.join(n)).unwrap();
    }
    let stranger = std::fs::read_to_string(bk.join("serial-1009.toml"))
        .unwrap()
        .replace("serial = 1009", "serial = 4242")
        .replace("name = \"EE\"", "name = \"EE2\"");
    std::fs::write(bk2.join("serial-4242.toml"), stranger).unwrap();
    let e = fails(&["record", "restore", "--bus", &bus, s(&bk2)]);
    assert!(
        e.contains("unknown serial 4242") && e.contains("nothing was written"),
        "{e}"
    );
    std::fs::remove_file(bk2.join("serial-4242.toml")).unwrap();
    std::fs::remove_file(bk2.join("serial-1002.toml")).unwrap();
    let e = fails(&["record", "restore", "--bus", &bus, s(&bk2)]);
    assert!(e.contains("missing serial 1002: node 2"), "{e}");
    // Another revision in one file: refused before anything is written.
    std::fs::copy(bk.join("serial-1002.toml"), bk2.join("serial-1002.toml")).unwrap();
    let f1005 = bk2.join("serial-1005.toml");
    let t = std::fs::read_to_string(&f1005).unwrap();
    assert!(t.contains("\nrevision = 1\n"), "{t}");
    std::fs::write(&f1005, t.replace("\nrevision = 1\n", "\nrevision = 2\n")).unwrap();
    let e = fails(&["record", "restore", "--bus", &bus, s(&bk2)]);
    assert!(
        e.contains("node 7 (serial 1005) is vendor 0xa1d, product 1, revision 1")
            && e.contains("revision 2")
            && e.contains("nothing was written"),
        "{e}"
    );
    assert_eq!(python_upload(port, 4), std::fs::read(&bundled_bin).unwrap());
    let out = ok(&["record", "restore", "--bus", &bus, s(&bk)]);
    assert_eq!(out.matches("read back identical").count(), 9, "{out}");
    assert_eq!(python_upload(port, 4), new);

    // `commission --trace` over socketcand: the frames the host saw, host time stamps, in the
    // simulator's candump format — as many as the report counts, sent and received.
    let trace = d.join("commission.log");
    let t0 = std::time::Instant::now();
    let out = ok(&["commission", "--bus", &bus, "--trace", s(&trace)]);
    let wall = t0.elapsed().as_secs_f64();
    let frames: usize = out
        .split(" frames,")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame count in {out}"));
    let log = sim::trace::parse_log(&std::fs::read_to_string(&trace).unwrap()).unwrap();
    assert_eq!(log.len(), frames, "{out}");
    assert!(log.windows(2).all(|w| w[0].time <= w[1].time));
    let last_s = log.last().unwrap().time.as_micros() as f64 / 1e6;
    assert!(
        last_s > 0.0 && last_s < wall,
        "last frame at {last_s} s, command took {wall} s"
    );
    let ids = |lo: u16, hi: u16| {
        log.iter()
            .filter(|e| e.frame.cob_id().is_some_and(|c| (lo..=hi).contains(&c)))
            .count()
    };
    assert!(
        ids(0x7E5, 0x7E5) > 0 && ids(0x7E4, 0x7E4) > 0,
        "LSS both ways"
    );
    assert!(
        ids(0x601, 0x67F) > 0 && ids(0x581, 0x5FF) > 0,
        "SDO both ways"
    );
    assert!(log.iter().all(|e| e.channel == "can0"));

    sim.sigterm();
    sim.finish(std::time::Duration::from_secs(20));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_power_cut_during_a_write_is_reported_and_the_old_record_stays() {
    let d = scratch("cut");
    let n4 = d.join("n4.toml");
    ok(&[
        "record",
        "read",
        "--bus",
        "sim:#I",
        "--node",
        "4",
        "-o",
        s(&n4),
    ]);
    let n4new = d.join("n4new.toml");
    std::fs::write(
        &n4new,
        with_friction(&std::fs::read_to_string(&n4).unwrap(), "12.5"),
    )
    .unwrap();
    let spec = format!("{}#PB2.1", n4new.display());
    // Without a cut it is written.
    let out = ok(&["record", "write", "--bus", "sim:#I", "--node", "4", &spec]);
    assert!(out.contains("read back identical"), "{out}");
    for (cut, step) in [
        ("request:8", "downloading the record to 0x2000"),
        ("save", "reading the record back"),
        ("commit:4", "saving the record (0x1010:1"),
    ] {
        let e = fails(&[
            "record",
            "write",
            "--bus",
            "sim:#I",
            "--node",
            "4",
            &spec,
            "--sim-cut",
            cut,
        ]);
        assert!(
            e.contains("node 4 (serial 1003)") && e.contains(step),
            "{cut}: {e}"
        );
        assert!(
            e.contains("after power-up node 4 serves the old record")
                && e.contains("the old record is active"),
            "{cut}: {e}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}
