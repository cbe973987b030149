//! The real-time loop with a CAN arm side, end to end with the real binaries: `modrob bus`
//! commissions the arm over a CAN bus, configures the cyclic SYNC/PDO exchange and runs the
//! iceoryx2 bus cycle; `modrob control` takes the model from the records the bus publishes (no
//! characterization file) and closes the loop.
//!
//! * `sim:` — the simulated CAN bus in the bus process (firmware of every module + plant);
//! * `socketcand:` — `modrob sim --socketcand` as a third process, exactly the path to real
//!   hardware behind a socketcand daemon; a fourth client on the same server watches the frames
//!   (what the arm's bus actually carried: quick stop on a dead controller, NMT at the end).
//!
//! Debug builds on a shared 2-core VM: 250 Hz, generous firmware command deadline, host
//! heartbeat consumer time, TPDO-miss and module-heartbeat limits (`--command-deadline-ms`,
//! `--consumer-timeout-ms`, `--max-tpdo-misses`, `--heartbeat-timeout-ms`) so a stall of the
//! machine is not mistaken for a fault; speed is `modrob bench loop`'s business.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use modrob_canopen::bus::CanBus;
use modrob_canopen::bus::socketcand::SocketcandBus;
use protocol::record::ModuleKind;
use protocol::wire::CanFrame;

#[path = "support/procs.rs"]
mod procs;
use procs::{Proc, modules, serial};

fn arm(name: &str) -> String {
    procs::arm_name("c", name)
}

/// `modrob bus` limits that ride out stalls of a loaded machine (module docs).
const TOLERANT: [&str; 6] = [
    "--consumer-timeout-ms",
    "1000",
    "--max-tpdo-misses",
    "50",
    "--heartbeat-timeout-ms",
    "2000",
];

/// Node-IDs of the joints of assembly `a` (chain addressing numbers the modules 1, 2, … base
/// first).
fn joint_nodes(a: &str) -> Vec<u8> {
    modrob_records::characterization::load_assembly(&modrob_records::default_modules(), a)
        .unwrap()
        .iter()
        .enumerate()
        .filter(|(_, r)| r.kind() == ModuleKind::Joint)
        .map(|(i, _)| i as u8 + 1)
        .collect()
}

/// `modrob bus` on the in-process simulated CAN bus of `assembly` at 250 Hz for at most 60 s,
/// with `extra` arguments.
fn sim_bus(arm: &str, assembly: &str, extra: &[&str]) -> Proc {
    let spec = format!("sim:{}#{assembly}", modules());
    let mut args = vec![
        "bus",
        "--arm",
        arm,
        "--bus",
        &spec,
        "--rate",
        "250",
        "--duration",
        "60",
        "--command-deadline-ms",
        "1000",
    ];
    args.extend_from_slice(extra);
    Proc::spawn(&args)
}

/// `modrob control` with inverse dynamics and the model from the bus, enabling the arm, 2 s.
fn enabled_id_controller(arm: &str) -> Proc {
    Proc::spawn(&[
        "control",
        "--arm",
        arm,
        "--controller",
        "id",
        "--enable",
        "--duration",
        "2",
    ])
}

#[test]
fn in_process_can_bus_tracks_with_the_model_from_the_bus() {
    let _s = serial();
    let arm = arm("sim");
    // With the module catalogue (`--known`, order unknown): it orders the addressing's guesses
    // only; the arm found is the same.
    let catalogue = modules();
    let tolerant: Vec<&str> = ["--max-missed", "100000", "--known", catalogue.as_str()]
        .into_iter()
        .chain(TOLERANT)
        .collect();
    let mut bus = sim_bus(&arm, "II", &tolerant);
    let c = bus.wait_event("commissioned", Duration::from_secs(60));
    assert_eq!(c["modules"], 8, "{c}");
    assert_eq!(c["joints"], 6, "{c}");
    // No --modules/--assembly: the controller builds its model from the bus's records.
    let mut ctl = Proc::spawn(&[
        "control",
        "--arm",
        &arm,
        "--controller",
        "id",
        "--enable",
        "--duration",
        "3",
    ]);
    let (code, out) = ctl.finish(Duration::from_secs(60));
    assert_eq!(code, 0, "{out:?}");
    let t = &out[0]["tracking"];
    assert_eq!(out[0]["exit"], "duration", "{out:?}");
    let (rms, max) = (
        t["rms_all"].as_f64().unwrap(),
        t["max_all"].as_f64().unwrap(),
    );
    eprintln!("sim: bus CAN arm, ID: rms {rms:.3e} max {max:.3e} rad");
    // Inverse dynamics over SYNC/PDO (one period of latency, ‰ torque quantization, encoder
    // counts) on the paper trajectory: a few mrad at most, far below a diverging loop's error.
    assert!(max < 1e-2 && rms < 2e-3, "{t}");
    bus.sigterm();
    let (code, out) = bus.finish(Duration::from_secs(20));
    assert_eq!(code, 0, "{out:?}");
    let s = out.iter().find(|v| v.get("summary").is_some()).unwrap();
    // In virtual time no TPDO can be late: every cycle sampled every joint.
    assert_eq!(s["can"]["missed_tpdos"], 0, "{s}");
    assert_eq!(s["can"]["late_tpdos"], 0, "{s}");
    assert!(s["can"]["cycles"].as_u64().unwrap() >= 750, "{s}");
}

/// Frames seen by a socketcand client, with the wall time they arrived.
struct Observer {
    frames: Arc<Mutex<Vec<(Instant, CanFrame)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Observer {
    fn connect(port: u16) -> Observer {
        let mut bus = SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
        let frames = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (f, s) = (frames.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                let deadline = bus.now() + protocol::time::Duration::from_millis(20);
                match bus.recv(deadline) {
                    Ok(Some(fr)) => f.lock().unwrap().push((Instant::now(), fr)),
                    Ok(None) => {}
                    Err(_) => break,
                }
            }
        });
        Observer {
            frames,
            stop,
            thread: Some(thread),
        }
    }

    fn since(&self, t: Instant) -> Vec<CanFrame> {
        let f = self.frames.lock().unwrap();
        f.iter()
            .filter(|(at, _)| *at >= t)
            .map(|(_, f)| *f)
            .collect()
    }
}

impl Drop for Observer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// SDO expedited download of a 2-byte controlword `cw` to `node` (0x600 + node, 2B 40 60 00).
fn is_controlword(f: &CanFrame, node: u8, cw: u16) -> bool {
    let b = cw.to_le_bytes();
    f.cob_id() == Some(0x600 + u16::from(node))
        && f.payload().len() == 8
        && f.payload()[..6] == [0x2B, 0x40, 0x60, 0x00, b[0], b[1]]
}

#[test]
fn socketcand_arm_tracks_safe_stops_on_a_killed_controller_and_resumes_on_enable() {
    let _s = serial();
    let arm = arm("scd");
    let m = modules();
    let (mut sim, port) = procs::sim_socketcand(&[
        "sim",
        "--modules",
        &m,
        "--assembly",
        "II",
        "--socketcand",
        "127.0.0.1:0",
        "--duration",
        "300",
        "--command-deadline-ms",
        "1000",
        // The plant these tests were written against (the default is assembly-dependent).
        "--plant-friction",
        "nominal",
    ]);
    let watch = Observer::connect(port);
    let spec = format!("socketcand:127.0.0.1:{port}/can0");
    let mut bus = Proc::spawn(
        &[
            "bus",
            "--arm",
            &arm,
            "--bus",
            &spec,
            "--rate",
            "250",
            "--max-missed",
            "25",
            "--duration",
            "300",
            "--watchdog-ms",
            "100000",
            "--assembly",
            "II",
        ]
        .into_iter()
        .chain(TOLERANT)
        .collect::<Vec<_>>(),
    );
    let c = bus.wait_event("commissioned", Duration::from_secs(60));
    assert_eq!(c["joints"], 6, "{c}");
    // This controller loads assembly II from the file: the bus's records must hash the same.
    let mut a = Proc::spawn(&[
        "control",
        "--arm",
        &arm,
        "--modules",
        &m,
        "--assembly",
        "II",
        "--controller",
        "id",
        "--enable",
    ]);
    bus.wait_event("enabled", Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(1500));
    // Torque frames were on the bus while running: RPDOs with non-zero payload.
    let running = watch.since(Instant::now() - Duration::from_millis(1000));
    assert!(
        running
            .iter()
            .any(|f| (0x201..=0x27F).contains(&f.cob_id().unwrap_or(0))
                && f.payload().iter().any(|b| *b != 0)),
        "no torque RPDOs while running"
    );
    let killed = Instant::now();
    a.kill9();
    let stop = bus.wait_event("safe-stop", Duration::from_secs(20));
    assert_eq!(stop["reason"], "absent", "{stop}");
    assert_eq!(stop["consecutive_missed"], 25, "{stop}");
    // On the bus: every joint got quick stop (0x02) then disable voltage (0x00), in that order.
    std::thread::sleep(Duration::from_millis(500));
    let after = watch.since(killed);
    for n in joint_nodes("II") {
        let qs = after.iter().position(|f| is_controlword(f, n, 0x02));
        let dv = after.iter().rposition(|f| is_controlword(f, n, 0x00));
        assert!(
            matches!((qs, dv), (Some(q), Some(d)) if q < d),
            "node {n}: quick stop {qs:?}, disable {dv:?}"
        );
    }
    // After the quick stop, every torque frame is zero.
    let first_qs = after
        .iter()
        .position(|f| f.cob_id().is_some_and(|id| (0x601..=0x67F).contains(&id)))
        .unwrap();
    for f in &after[first_qs..] {
        if (0x201..=0x27F).contains(&f.cob_id().unwrap_or(0)) {
            assert!(
                f.payload().iter().all(|b| *b == 0),
                "torque after safe stop: {f:?}"
            );
        }
    }

    // A new controller with --enable resumes; this one takes the model from the bus.
    let mut b = enabled_id_controller(&arm);
    let en = bus.wait_event("enabled", Duration::from_secs(30));
    assert!(en["cycle"].as_u64().unwrap() > stop["cycle"].as_u64().unwrap());
    let (code, out) = b.finish(Duration::from_secs(60));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "duration", "{out:?}");
    let t = &out[0]["tracking"];
    eprintln!(
        "socketcand arm, ID after re-enable: rms {} max {} rad",
        t["rms_all"], t["max_all"]
    );
    assert!(t["max_all"].as_f64().unwrap() < 2e-2, "{t}");

    // SIGTERM: the bus process brings the arm to rest — NMT enter pre-operational per joint.
    let end = Instant::now();
    bus.sigterm();
    let (code, out) = bus.finish(Duration::from_secs(30));
    assert_eq!(code, 0, "{out:?}");
    let s = out.iter().find(|v| v.get("summary").is_some()).unwrap();
    eprintln!("socketcand bus summary: {s}");
    std::thread::sleep(Duration::from_millis(300));
    let tail = watch.since(end);
    for n in joint_nodes("II") {
        assert!(
            tail.iter()
                .any(|f| f.cob_id() == Some(0x000) && f.payload() == [0x80, n]),
            "no NMT pre-operational for node {n}"
        );
    }
    drop(watch);
    sim.kill9();
}

/// The on-the-fly promise in operation: a module of the running arm stops answering (the end
/// effector, scripted power-off at 3 s of simulated time); the bus process's heartbeat watch
/// names it, brings the arm to rest, commissions the eight modules that answer and publishes
/// their model; the running controller stops, a new one takes the new model from the bus and
/// must enable the arm again. (Power-off silences the module; the plant still carries its mass,
/// so the new model misses it: tracking is stable but not as tight as before.)
#[test]
fn a_vanished_module_is_recommissioned_and_a_new_controller_takes_the_new_model() {
    let _s = serial();
    let arm = arm("recommission");
    let mut bus = sim_bus(
        &arm,
        "I",
        &[
            "--recommission",
            "--script",
            "3:off:8",
            "--consumer-timeout-ms",
            "1000",
        ],
    );
    let c = bus.wait_event("commissioned", Duration::from_secs(60));
    assert_eq!(c["modules"], 9, "{c}");
    let mut first = Proc::spawn(&["control", "--arm", &arm, "--controller", "id", "--enable"]);
    bus.wait_event("enabled", Duration::from_secs(30));
    let re = bus.wait_event("re-commissioning", Duration::from_secs(60));
    let cause = re["cause"].as_str().unwrap();
    assert!(
        cause.contains("node 9 (serial 1009)") && cause.contains("no heartbeat"),
        "{re}"
    );
    let c2 = bus.wait_event("commissioned", Duration::from_secs(60));
    assert_eq!(c2["modules"], 8, "{c2}");
    let serials: Vec<u64> = c2["serials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(serials, [1001, 1002, 1007, 1003, 1004, 1008, 1005, 1006]);
    let (code, out) = first.finish(Duration::from_secs(30));
    assert!(
        out[0]["exit"] == "bus-shutdown" || out[0]["exit"] == "model-changed",
        "first controller: {code} {out:?}"
    );
    let mut second = enabled_id_controller(&arm);
    let en = bus.wait_event("enabled", Duration::from_secs(30));
    assert!(en["cycle"].as_u64().is_some());
    let (code, out) = second.finish(Duration::from_secs(60));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "duration", "{out:?}");
    let t = &out[0]["tracking"];
    eprintln!(
        "after re-commissioning: rms {} max {} rad",
        t["rms_all"], t["max_all"]
    );
    assert!(t["max_all"].as_f64().unwrap() < 2e-2, "{t}");
    bus.sigterm();
    let (code, out) = bus.finish(Duration::from_secs(30));
    assert_eq!(code, 0, "{out:?}");
    let s = out.iter().find(|v| v.get("summary").is_some()).unwrap();
    assert_eq!(s["recommissions"], 1, "{s}");
}
