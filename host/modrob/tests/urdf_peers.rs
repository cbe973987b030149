//! `modrob urdf` against three independent URDF readers: runs tests/py/urdf_peers.py against
//! this build's `modrob` — urdfdom's `check_urdf` accepts the file, Pinocchio and yourdfpy load
//! it and agree on every frame at random q (and with `modrob dynamics`' tool pose), links and
//! joints are named by their modules, the visual/collision primitives sit on the joints Pinocchio
//! places, the limits are the records', and the `<ros2_control>` block has each joint's effort
//! command and position/velocity state interfaces. Skips, with a message, only if `import
//! pinocchio, yourdfpy` still fails after `python3 -m pip install -r tests/py/requirements.txt`;
//! the script itself says when `check_urdf` is not on PATH.

use std::path::Path;
use std::process::Command;

fn has_peers() -> bool {
    Command::new("python3")
        .args(["-c", "import pinocchio, yourdfpy"])
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn urdf_loads_in_pinocchio_yourdfpy_and_urdfdom() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    if !has_peers() {
        let _ = Command::new("python3")
            .args(["-m", "pip", "install", "--quiet", "-r"])
            .arg(root.join("tests/py/requirements.txt"))
            .status();
        if !has_peers() {
            println!(
                "SKIPPED urdf_loads_in_pinocchio_yourdfpy_and_urdfdom: `import pinocchio, yourdfpy` fails after pip install"
            );
            return;
        }
    }
    let out = Command::new("python3")
        .arg(root.join("tests/py/urdf_peers.py"))
        .args(["--modrob", env!("CARGO_BIN_EXE_modrob")])
        .arg("--modules")
        .arg(root.join("data/modules/schunk-lwa4p.toml"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "URDF peers failed");
    assert!(stdout.contains("urdf peers: all checks passed"));
}
