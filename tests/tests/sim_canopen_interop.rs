//! The real peer: python `canopen` 2.4.1 (pip) reads identity and record of every module of
//! LWA-4P assembly I from `modrob sim --socketcand … --node-ids stored`, by segmented and block
//! upload, byte-identical to `modrob record encode`, with the EDS from `modrob eds` (runs
//! `tests/py/test_canopen_interop.py`). Skips with a message only if `canopen` can neither be
//! imported nor installed with pip.

use std::path::PathBuf;
use std::process::Command;

fn canopen_available() -> bool {
    let import = || {
        Command::new("python3")
            .args([
                "-c",
                "import canopen, tomllib; assert canopen.__version__ == '2.4.1'",
            ])
            .status()
            .is_ok_and(|s| s.success())
    };
    if import() {
        return true;
    }
    let _ = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet", "canopen==2.4.1"])
        .status();
    import()
}

#[test]
fn python_canopen_reads_identity_record_and_eds_of_every_module() {
    if !canopen_available() {
        eprintln!(
            "SKIPPED: python canopen 2.4.1 is not importable and `pip install canopen==2.4.1` failed"
        );
        return;
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let modrob = PathBuf::from(env!("CARGO_BIN_EXE_modrob_for_tests"));
    let work = std::env::temp_dir().join(format!("modrob-canopen-interop-{}", std::process::id()));
    let out = Command::new("python3")
        .arg(root.join("tests/py/test_canopen_interop.py"))
        .arg(&modrob)
        .arg(root.join("data/modules/schunk-lwa4p.toml"))
        .arg("I")
        .arg(&work)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "python canopen interop failed:\n{stdout}\n{stderr}"
    );
    assert!(stdout.contains("OK: 9 modules of assembly I"), "{stdout}");
    assert_eq!(stdout.matches("segmented == block == encode").count(), 9);
    let _ = std::fs::remove_dir_all(&work);
}
