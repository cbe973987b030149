//! CiA 301 / 402 conformance of every module, walked by a foreign tool: python `canopen` 2.4.1
//! over `modrob sim --socketcand` (runs `tests/py/test_eds_conformance.py`). Every EDS of the
//! bundled characterization file passes the CiA 306 lint (`tests/py/eds_lint.py`, which first
//! shows it finds each of a set of broken variants); on assembly I every object and sub-index of
//! each node's EDS reads back with its declared type and access, read-only writes abort
//! 0x06010002, 0x1005 / 0x1014 hold and check their values, joints are CiA 402 drives with
//! 0x6502, links and the end effector claim no profile. Fails (does not skip) when the peer is
//! missing: `pip install -r tests/py/requirements.txt` installs it.

use std::path::PathBuf;
use std::process::Command;

#[test]
fn every_eds_object_reads_back_with_its_type_and_access_and_the_eds_passes_the_lint() {
    let import = Command::new("python3")
        .args([
            "-c",
            "import canopen, tomllib; assert canopen.__version__ == '2.4.1'",
        ])
        .output()
        .expect("running python3");
    assert!(
        import.status.success(),
        "python canopen 2.4.1 is needed (pip install -r tests/py/requirements.txt): {}",
        String::from_utf8_lossy(&import.stderr)
    );
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let modrob = PathBuf::from(env!("CARGO_BIN_EXE_modrob_for_tests"));
    let work = std::env::temp_dir().join(format!("modrob-eds-conformance-{}", std::process::id()));
    let out = Command::new("python3")
        .arg(root.join("tests/py/test_eds_conformance.py"))
        .arg(&modrob)
        .arg(root.join("data/modules/schunk-lwa4p.toml"))
        .arg("I")
        .arg(&work)
        .output()
        .expect("running tests/py/test_eds_conformance.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "EDS conformance failed:\n{stdout}\n{stderr}"
    );
    // All nine modules of the file linted (6 joints, 2 links, the end effector), nine walked.
    let linted = stdout
        .lines()
        .filter(|l| l.starts_with("lint ") && l.ends_with("): OK"))
        .count();
    assert_eq!(linted, 9, "{stdout}");
    assert!(stdout.contains("lint EE (end_effector): OK"), "{stdout}");
    assert!(stdout.contains("OK: 9 modules of assembly I"), "{stdout}");
    assert_eq!(stdout.matches("CiA 301/402 objects OK").count(), 9);
    let _ = std::fs::remove_dir_all(&work);
}
