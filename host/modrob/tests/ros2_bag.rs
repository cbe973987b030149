//! `--record FILE.mcap`: the run as a ROS 2 bag, read back by a foreign reader — Python
//! `rosbags` (pinned in `tests/py/requirements.txt`; `tests/py/bag_check.py`) with the types
//! registered from the bag's own ros2msg schemas — and compared message by message with the
//! run's `run.csv`. Fails, not skips, when `rosbags` is missing.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

fn check(bag: &Path, csv: &Path) -> Value {
    let ok = Command::new("python3")
        .args(["-c", "import rosbags"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "python3 cannot import rosbags: pip install -r tests/py/requirements.txt"
    );
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = Command::new("python3")
        .arg(root.join("tests/py/bag_check.py"))
        .arg("--bag")
        .arg(bag)
        .arg("--csv")
        .arg(csv)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "bag_check.py: {}\n{}{stdout}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).unwrap()
}

#[test]
fn experiment_bag_has_every_row_of_run_csv() {
    let dir = std::env::temp_dir().join(format!("modrob-bag-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bag = dir.join("run.mcap");
    let st = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args([
            "experiment",
            "--assembly",
            "I",
            "--controller",
            "pbafc",
            "--duration",
            "1",
        ])
        .arg("--out")
        .arg(&dir)
        .arg("--record")
        .arg(&bag)
        .status()
        .unwrap();
    assert!(st.success(), "{st}");
    let v = check(&bag, &dir.join("run.csv"));
    eprintln!("bag: {v}");
    assert_eq!(
        v["types"]["/joint_states"], "sensor_msgs/msg/JointState",
        "{v}"
    );
    assert_eq!(
        v["types"]["/robot_description"], "std_msgs/msg/String",
        "{v}"
    );
    let rows = v["rows"].as_u64().unwrap();
    // 1 s at the experiment's default 500 Hz.
    assert!(rows >= 499, "{v}");
    assert_eq!(v["counts"]["/joint_states"], rows, "{v}");
    assert_eq!(v["counts"]["/modrob/events"], 2, "{v}");
    let _ = std::fs::remove_dir_all(&dir);
}
