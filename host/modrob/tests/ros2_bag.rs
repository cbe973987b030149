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

/// `modrob bus --record`: every message of the bag decodes with `rosbags` (types from the
/// bag's own schemas), and the joint states written plus those the recorder reports as not
/// seen account for every cycle the bus ran.
#[test]
fn bus_bag_decodes_and_accounts_for_every_cycle() {
    let dir = std::env::temp_dir().join(format!("modrob-busbag-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bag = dir.join("bus.mcap");
    let spec = format!(
        "sim-plant:{}#II",
        modrob_records::default_modules().display()
    );
    let arm = format!("b{}-rec", std::process::id());
    let out = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args([
            "bus",
            "--arm",
            &arm,
            "--bus",
            &spec,
            "--rate",
            "250",
            "--duration",
            "2",
        ])
        .arg("--record")
        .arg(&bag)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let rec = lines
        .iter()
        .find(|v| v["event"] == "recorded")
        .unwrap_or_else(|| panic!("no recorded event: {lines:?}"));
    let summary = lines.iter().find(|v| v.get("summary").is_some()).unwrap();
    let cycles = summary["summary"]["cycles"].as_u64().unwrap();
    let (js, dropped) = (
        rec["record"]["joint_states"].as_u64().unwrap(),
        rec["record"]["dropped_states"].as_u64().unwrap(),
    );
    assert!(
        js > 0 && js + dropped + 1 >= cycles,
        "{rec} vs {cycles} cycles"
    );
    let script = "import sys\nfrom pathlib import Path\nfrom rosbags.rosbag2.storage_mcap import McapReader\n\
from rosbags.typesys import Stores, get_types_from_msg, get_typestore\n\
r = McapReader(Path(sys.argv[1])); r.open(); st = get_typestore(Stores.EMPTY)\n\
for c in r.connections: st.register(get_types_from_msg(c.msgdef.data, c.msgtype))\n\
n = {}\n\
for c, ts, raw in r.messages(r.connections):\n    st.deserialize_cdr(raw, c.msgtype); n[c.topic] = n.get(c.topic, 0) + 1\n\
print(n.get('/joint_states', 0), n.get('/robot_description', 0), n.get('/diagnostics', 0))\n";
    let py = Command::new("python3")
        .args(["-c", script])
        .arg(&bag)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let counts: Vec<u64> = String::from_utf8_lossy(&py.stdout)
        .split_whitespace()
        .map(|s| s.parse().unwrap())
        .collect();
    assert_eq!(counts[0], js, "joint_states in the bag vs reported");
    assert_eq!(counts[1], 1, "robot_description");
    assert!(counts[2] >= 1, "diagnostics");
    let _ = std::fs::remove_dir_all(&dir);
}
