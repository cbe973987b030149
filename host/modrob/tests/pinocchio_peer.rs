//! Pinocchio as a peer: runs tests/py/pinocchio_peer.py against this build's `modrob`: URDF export
//! and `modrob dynamics` against pin.rnea, pin.crba, pin.computeGeneralizedGravity and the tool
//! frame placement, on LWA-4P I, II, III and random assemblies; tolerance 1e-9 relative, stated in
//! the script. Skips, with a message, only if `import pinocchio` still fails after
//! `python3 -m pip install pin`.

use std::path::Path;
use std::process::Command;

fn has_pinocchio() -> bool {
    Command::new("python3")
        .args(["-c", "import pinocchio"])
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn pinocchio_agrees_with_modrob() {
    if !has_pinocchio() {
        let _ = Command::new("python3")
            .args(["-m", "pip", "install", "--quiet", "pin"])
            .status();
        if !has_pinocchio() {
            println!(
                "SKIPPED pinocchio_agrees_with_modrob: `import pinocchio` fails after `python3 -m pip install pin`"
            );
            return;
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = Command::new("python3")
        .arg(root.join("tests/py/pinocchio_peer.py"))
        .args(["--modrob", env!("CARGO_BIN_EXE_modrob")])
        .arg("--modules")
        .arg(root.join("data/modules/schunk-lwa4p.toml"))
        .args(["--random", "6"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "pinocchio peer failed");
    assert!(stdout.contains("all checks passed"));
}
