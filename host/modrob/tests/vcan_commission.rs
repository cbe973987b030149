//! The simulated arm on a kernel CAN interface, with the real binaries in separate processes:
//! `modrob sim --socketcan vcan0` puts the modules (unchanged firmware, chain lines) on the
//! interface, and every other program reaches them through the kernel exactly as on a real bus:
//!
//! * `modrob commission --bus socketcan:vcan0` commissions assemblies I, II and III; the model it
//!   reports equals `modrob model`'s;
//! * `candump -L vcan0` of a commissioning run parses back with our trace reader
//!   (`sim::trace::parse_log`), and carries exactly the frames the simulated bus carried
//!   (`modrob sim --trace`);
//! * python-canopen over python-can's `socketcan` interface reads 0x1018 and 0x2000 (segmented
//!   and block) from every node, byte-identical to `modrob record encode`, with each node's EDS
//!   loaded (`tests/py/test_canopen_interop.py --socketcan`).
//!
//! These tests need a kernel CAN interface: they run when `MODROB_VCAN` names one
//! (`scripts/vcan-guest` sets `MODROB_VCAN=vcan0`, in a QEMU guest on a machine without
//! kernel CAN) and FAIL if it is then missing; without the variable they pass after printing
//! that they were skipped. CI runs them through `scripts/vcan-guest` (`.ci/run`, stage
//! "SocketCAN"). Timing inside a TCG guest is emulation: bounds here are generous, figures
//! are printed, not asserted.

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

#[path = "support/procs.rs"]
mod procs;
use procs::{Proc, modules, serial, vcan};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_modrob")
}

/// `modrob ARGS` to completion; stdout, panicking with stderr on failure.
fn modrob(args: &[&str]) -> String {
    let out = Command::new(bin()).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "modrob {args:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// `modrob sim --socketcan IFACE` of `assembly` with `extra` arguments, once it serves.
fn sim_on(iface: &str, assembly: &str, extra: &[&str]) -> Proc {
    let m = modules();
    let mut args = vec![
        "sim",
        "--modules",
        &m,
        "--assembly",
        assembly,
        "--socketcan",
        iface,
        "--duration",
        "600",
        // Commissioning needs no physics; the plant alone would not keep up with real time in
        // an emulated (TCG) guest.
        "--no-plant",
    ];
    args.extend_from_slice(extra);
    let mut sim = Proc::spawn(&args);
    sim.wait_line(Duration::from_secs(60), |l| {
        l.starts_with("modrob sim: serving") && l.contains(&format!("on socketcan {iface}"))
    });
    sim
}

/// Serials of `assembly`'s modules, base first.
fn serials(assembly: &str) -> Vec<u64> {
    modrob_records::characterization::load_assembly(&modrob_records::default_modules(), assembly)
        .unwrap()
        .iter()
        .map(|r| u64::from(r.identity.serial))
        .collect()
}

/// A scratch directory of this test process, removed when dropped.
struct Scratch(std::path::PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("modrob-vcan-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Scratch(p)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The master's LSS window here, ms. Its real-bus default (10 ms) assumes answers within a few
/// ms; inside a TCG guest on a loaded 2-core machine they come up to ~400 ms late, and the
/// default window lost the chain after node 1 (or mismatched a record and its LSS address) in
/// 2 of 3 runs measured there — a known limit of the fixed-window master (issue 14, item 4:
/// windows counted from the own-frame echo), not of the bus.
const LSS_WINDOW_MS: &str = "100";

/// `modrob commission --bus socketcan:IFACE --json`: its JSON and its wall time.
fn commission(iface: &str) -> (Value, Duration) {
    let t0 = Instant::now();
    let out = Command::new(bin())
        .args([
            "commission",
            "--bus",
            &format!("socketcan:{iface}"),
            "--json",
            "--lss-window-ms",
            LSS_WINDOW_MS,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let wall = t0.elapsed();
    assert!(
        out.status.success(),
        "commission over socketcan:{iface}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    (serde_json::from_slice(&out.stdout).unwrap(), wall)
}

/// Assemblies I, II and III, each commissioned over the kernel interface from power-up
/// (unconfigured node-IDs, chain addressing): every module found in chain order with its
/// serial, and the model equal to `modrob model --assembly A --json` in everything but the
/// assembly's name (the bus does not know it).
#[test]
fn commissioning_over_socketcan_finds_every_assembly_with_the_model_of_modrob_model() {
    let Some(iface) = vcan("commissioning_over_socketcan") else {
        return;
    };
    let _g = serial();
    let m = modules();
    for a in ["I", "II", "III"] {
        let sim = sim_on(&iface, a, &[]);
        let (got, wall) = commission(&iface);
        drop(sim);
        let got_serials: Vec<u64> = got["modules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["serial"].as_u64().unwrap())
            .collect();
        assert_eq!(
            got_serials,
            serials(a),
            "assembly {a}: modules in chain order"
        );
        for (k, md) in got["modules"].as_array().unwrap().iter().enumerate() {
            assert_eq!(md["node_id"], k + 1, "assembly {a}: node-ID of {md}");
        }
        let mut model: Value = serde_json::from_str(&modrob(&[
            "model",
            "--modules",
            &m,
            "--assembly",
            a,
            "--json",
        ]))
        .unwrap();
        let mut got_model = got["model"].clone();
        model["assembly"] = Value::Null;
        got_model["assembly"] = Value::Null;
        assert_eq!(
            got_model, model,
            "assembly {a}: model over socketcan:{iface}"
        );
        eprintln!(
            "assembly {a}: commissioned over socketcan:{iface} in {:.1} ms wall (process), {} ms by the master's clock, {} frames",
            wall.as_secs_f64() * 1e3,
            got["timing"]["wall_ms"],
            got["timing"]["frames"]
        );
    }
}

/// Frames as `ID#DATA` strings (the candump notation), counted.
fn multiset(frames: impl Iterator<Item = protocol::wire::CanFrame>) -> BTreeMap<String, usize> {
    let mut m = BTreeMap::new();
    for f in frames {
        let mut s = String::new();
        sim::trace::format_line(&mut s, protocol::time::Instant::ZERO, "x", &f);
        let s = s.trim_start_matches("(0.000000) x ").to_owned();
        *m.entry(s).or_insert(0) += 1;
    }
    m
}

/// `candump -L` of a commissioning run over the kernel interface parses back with our trace
/// reader, line for line; and it carries exactly the frames the
/// simulated bus carried (`modrob sim --trace`): nothing lost, duplicated or invented between
/// the simulation, the kernel and the master.
#[test]
fn candump_of_a_commissioning_run_parses_back_and_matches_the_simulated_bus() {
    let Some(iface) = vcan("candump_of_a_commissioning_run") else {
        return;
    };
    let _g = serial();
    let dir = Scratch::new("candump");
    let sim_trace = dir.0.join("sim.log");
    let dump_path = dir.0.join("candump.log");
    let mut candump = Command::new("candump")
        .args(["-L", &iface])
        .stdout(std::fs::File::create(&dump_path).unwrap())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("candump (can-utils) must be installed");
    let mut sim = sim_on(&iface, "I", &["--trace", sim_trace.to_str().unwrap()]);
    let (got, _) = commission(&iface);
    assert_eq!(got["modules"].as_array().unwrap().len(), 9);
    // Let the last frames reach candump and the trace, then stop both.
    std::thread::sleep(Duration::from_millis(300));
    sim.sigterm();
    sim.wait_line(Duration::from_secs(20), |l| l.contains("frames written to"));
    // SAFETY: plain kill(2) of our own child.
    unsafe { libc::kill(candump.id() as i32, libc::SIGINT) };
    candump.wait().unwrap();

    let dump = std::fs::read_to_string(&dump_path).unwrap();
    let entries = sim::trace::parse_log(&dump).unwrap_or_else(|e| panic!("candump -L: {e}"));
    assert_eq!(
        entries.len(),
        dump.lines().count(),
        "every candump line parsed"
    );
    // (No ordering check of the timestamps: candump's are CLOCK_REALTIME, which an emulated
    // guest's clock steps backwards now and then — seen in the TCG guest.)
    assert!(entries.iter().all(|e| e.channel == iface));
    // The NMT reset, LSS and every node's SDO exchange are there.
    let on_kernel = multiset(entries.into_iter().map(|e| e.frame));
    // Standard ids: three hex digits before `#`.
    let ids: std::collections::BTreeSet<u32> = on_kernel
        .keys()
        .filter_map(|f| f.split_once('#'))
        .filter(|(id, _)| id.len() == 3)
        .map(|(id, _)| u32::from_str_radix(id, 16).unwrap())
        .collect();
    for id in [0x000, 0x7E5, 0x7E4] {
        assert!(ids.contains(&id), "no frame with id {id:#x} in candump");
    }
    for k in 1..=9u32 {
        assert!(
            ids.contains(&(0x600 + k)) && ids.contains(&(0x580 + k)),
            "no SDO of node {k}"
        );
    }
    let sim_log = std::fs::read_to_string(&sim_trace).unwrap();
    let sim_entries = sim::trace::parse_log(&sim_log).unwrap();
    let on_sim = multiset(sim_entries.into_iter().map(|e| e.frame));
    assert_eq!(
        on_kernel, on_sim,
        "frames on {iface} (candump) differ from the frames on the simulated bus"
    );
}

/// python-canopen (python-can's `socketcan` interface) against the modules on the kernel
/// interface: 0x1018 and 0x2000 (segmented and block upload) from every node of assembly I
/// byte-identical to `modrob record encode`, each node's EDS (`modrob eds`) loaded and objects
/// read by their EDS names (`tests/py/test_canopen_interop.py --socketcan IFACE`).
#[test]
fn python_canopen_over_socketcan_reads_identity_and_record_of_every_node() {
    let Some(iface) = vcan("python_canopen_over_socketcan") else {
        return;
    };
    let _g = serial();
    let dir = Scratch::new("python");
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/py/test_canopen_interop.py"
    );
    let out = Command::new("python3")
        .args([
            script,
            bin(),
            // The script reads the module names from the file itself: the repo's copy of the
            // bundled file (equal to it, `modrob-records` tests), not the bundled name.
            concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../data/modules/schunk-lwa4p.toml"
            ),
            "I",
            dir.0.to_str().unwrap(),
            "--socketcan",
            &iface,
        ])
        .output()
        .expect("python3");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python-canopen over socketcan: {}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("node ")).count(),
        9,
        "{stdout}"
    );
}
