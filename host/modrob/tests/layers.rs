//! The host's layers point one way (README "Crates"): production crates never depend on the
//! simulator, and no crate depends on a layer above it. Checked on the workspace's own graph from
//! `cargo metadata --no-deps` (offline, no resolution): the normal dependencies of every member,
//! for every platform, followed transitively. `sim` and `firmware` are workspace members, and no
//! registry crate can depend on them, so this graph sees every way to reach them. Dev- and
//! build-dependencies do not ship and are not counted.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use serde_json::Value;

/// Each host crate and the workspace crates it may reach through normal dependencies.
const LAYERS: &[(&str, &[&str])] = &[
    ("modrob-records", &["protocol"]),
    ("modrob-model", &["protocol"]),
    // ROS 2 message types, CDR and MCAP: nothing real-time, no workspace crate at all.
    ("modrob-ros2", &[]),
    (
        "modrob-canopen",
        &["protocol", "modrob-model", "modrob-records"],
    ),
    (
        "modrob-rt",
        &[
            "protocol",
            "modrob-model",
            "modrob-records",
            "modrob-canopen",
        ],
    ),
    // The update client: the image format is `protocol::image`, the indices `protocol::profile`.
    (
        "modrob-update",
        &[
            "protocol",
            "modrob-model",
            "modrob-records",
            "modrob-canopen",
        ],
    ),
    (
        "modrob-lab",
        &[
            "protocol",
            "firmware",
            "sim",
            "modrob-model",
            "modrob-records",
            "modrob-canopen",
            "modrob-rt",
        ],
    ),
];

/// Crates no production layer may reach at all (the lab and the binary are not production
/// layers in this sense: the lab is where the simulator lives, the binary offers both). The
/// firmware library is the module's side: the host talks to it through `protocol` only.
const NEVER_IN_PRODUCTION: &[&str] = &["sim", "firmware"];

/// `cargo metadata` of this workspace, waited for at most `limit`.
fn metadata(limit: Duration) -> Value {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../Cargo.toml");
    static CALLS: AtomicU32 = AtomicU32::new(0);
    let out_path = std::env::temp_dir().join(format!(
        "modrob-layers-{}-{}.json",
        std::process::id(),
        CALLS.fetch_add(1, Ordering::Relaxed)
    ));
    let out = std::fs::File::create(&out_path).expect("temporary file for cargo metadata");
    let mut child = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .arg("--manifest-path")
        .arg(&manifest)
        .stdout(out)
        .stderr(Stdio::inherit())
        .spawn()
        .expect("running cargo metadata");
    let end = Instant::now() + limit;
    let status = loop {
        if let Some(s) = child.try_wait().expect("waiting for cargo metadata") {
            break s;
        }
        if Instant::now() >= end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("cargo metadata did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "cargo metadata failed: {status}");
    let text = std::fs::read_to_string(&out_path).expect("reading cargo metadata's output");
    let _ = std::fs::remove_file(&out_path);
    serde_json::from_str(&text).expect("cargo metadata's output is JSON")
}

/// The workspace members by package id, and the normal dependencies of each on other members.
struct Graph {
    names: BTreeMap<String, String>,
    members: BTreeSet<String>,
    normal: BTreeMap<String, Vec<String>>,
}

fn graph(meta: &Value) -> Graph {
    let packages = meta["packages"].as_array().expect("packages");
    let mut names = BTreeMap::new();
    let mut by_name = BTreeMap::new();
    for p in packages {
        let id = p["id"].as_str().expect("package id").to_string();
        let name = p["name"].as_str().expect("package name").to_string();
        by_name.insert(name.clone(), id.clone());
        names.insert(id, name);
    }
    let members = names.keys().cloned().collect();
    let mut normal = BTreeMap::new();
    for p in packages {
        let deps = p["dependencies"]
            .as_array()
            .expect("dependencies")
            .iter()
            .filter(|d| d["kind"].is_null())
            .filter_map(|d| by_name.get(d["name"].as_str().expect("dependency name")))
            .cloned()
            .collect();
        normal.insert(p["id"].as_str().expect("package id").to_string(), deps);
    }
    Graph {
        names,
        members,
        normal,
    }
}

impl Graph {
    fn id_of(&self, name: &str) -> &str {
        let ids: Vec<&String> = self
            .members
            .iter()
            .filter(|id| self.names[*id] == name)
            .collect();
        assert_eq!(ids.len(), 1, "workspace member {name}: {ids:?}");
        ids[0]
    }

    /// Every package reachable from `root` by normal dependencies, with the chain that reaches it.
    fn reachable(&self, root: &str) -> BTreeMap<String, Vec<String>> {
        let mut seen: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let mut queue = VecDeque::from([(root.to_string(), vec![self.names[root].clone()])]);
        while let Some((id, chain)) = queue.pop_front() {
            for d in self.normal.get(&id).into_iter().flatten() {
                if seen.contains_key(d) {
                    continue;
                }
                let mut c = chain.clone();
                c.push(self.names[d].clone());
                seen.insert(d.clone(), c.clone());
                queue.push_back((d.clone(), c));
            }
        }
        seen
    }
}

/// The violations of [`LAYERS`] and [`NEVER_IN_PRODUCTION`] in `g`, one line each.
fn violations(g: &Graph) -> Vec<String> {
    let mut bad = Vec::new();
    for (krate, allowed) in LAYERS {
        let root = g.id_of(krate);
        for (id, chain) in g.reachable(root) {
            let name = &g.names[&id];
            let production = *krate != "modrob-lab";
            if production && NEVER_IN_PRODUCTION.contains(&name.as_str()) {
                bad.push(format!(
                    "{krate} depends on {name} (a production layer must not): {}",
                    chain.join(" → ")
                ));
            } else if g.members.contains(&id) && !allowed.contains(&name.as_str()) {
                bad.push(format!(
                    "{krate} depends on workspace crate {name}, allowed are {allowed:?}: {}",
                    chain.join(" → ")
                ));
            }
        }
    }
    bad
}

#[test]
fn host_layers_point_one_way() {
    let g = graph(&metadata(Duration::from_secs(120)));
    let bad = violations(&g);
    assert!(bad.is_empty(), "layer violations:\n{}", bad.join("\n"));
}

/// The check itself sees a violation: a graph in which `modrob-canopen` reaches `sim` through
/// `modrob-rt` is reported with both findings and the chains.
#[test]
fn a_production_crate_reaching_sim_is_reported() {
    let mut g = graph(&metadata(Duration::from_secs(120)));
    let canopen = g.id_of("modrob-canopen").to_string();
    let rt = g.id_of("modrob-rt").to_string();
    let sim = g.id_of("sim").to_string();
    g.normal.entry(rt.clone()).or_default().push(sim);
    g.normal.entry(canopen).or_default().push(rt);
    let bad = violations(&g);
    assert!(
        bad.contains(
            &"modrob-canopen depends on sim (a production layer must not): modrob-canopen → modrob-rt → sim"
                .to_string()
        ),
        "{bad:#?}"
    );
    assert!(
        bad.iter()
            .any(|l| l
                .starts_with("modrob-canopen depends on workspace crate modrob-rt, allowed are")),
        "{bad:#?}"
    );
    assert!(
        bad.contains(
            &"modrob-rt depends on sim (a production layer must not): modrob-rt → sim".to_string()
        ),
        "{bad:#?}"
    );
}
