//! The two-process real-time loop, end to end: the real `modrob bus` and `modrob control`
//! binaries over iceoryx2, the simulated arm behind them. Every test uses its own arm name (so
//! parallel tests do not share services) and bounded durations.
//!
//! The test binary is a debug build on a shared 2-core VM: rates are kept low (250 Hz) so a
//! cycle fits its period with room to spare; speed is measured by `modrob bench loop`, not here.

use std::time::{Duration, Instant};

use modrob_rt::control_loop::ControllerKind;

const RATE: u32 = 250;

#[path = "support/procs.rs"]
mod procs;
use procs::{Proc, modules, observe_state, serial};

fn arm(name: &str) -> String {
    procs::arm_name("t", name)
}

/// `modrob bus` on the simulated plant of assembly II, `modrob control` on the same.
trait RtProcs {
    fn bus(arm: &str, extra: &[&str]) -> Proc;
    fn control(arm: &str, extra: &[&str]) -> Proc;
}

impl RtProcs for Proc {
    fn bus(arm: &str, extra: &[&str]) -> Proc {
        let spec = format!("sim-plant:{}#II", modules());
        let rate = RATE.to_string();
        let mut args = vec!["bus", "--arm", arm, "--bus", &spec, "--rate", &rate];
        args.extend_from_slice(extra);
        Proc::spawn(&args)
    }

    fn control(arm: &str, extra: &[&str]) -> Proc {
        let m = modules();
        let mut args = vec!["control", "--arm", arm, "--modules", &m, "--assembly", "II"];
        args.extend_from_slice(extra);
        Proc::spawn(&args)
    }
}

#[test]
fn two_processes_track_like_the_in_process_run() {
    let _serial = serial();
    let arm = arm("track");
    let duration = 4.0;
    let mut bus = Proc::bus(&arm, &["--max-missed", "100000", "--duration", "30"]);
    let mut ctl = Proc::control(&arm, &["--controller", "id", "--enable", "--duration", "4"]);
    let (code, out) = ctl.finish(Duration::from_secs(40));
    assert_eq!(code, 0, "controller: {out:?}");
    let report = &out[0];
    assert_eq!(report["exit"], "duration");
    bus.sigterm();
    let (bus_code, bus_out) = bus.finish(Duration::from_secs(10));
    assert_eq!(bus_code, 0);
    let summary = bus_out.iter().find(|v| v.get("summary").is_some()).unwrap();
    let misses = summary["summary"]["deadline_misses"].as_u64().unwrap();

    let recs =
        modrob_records::characterization::load_assembly(&modrob_records::default_modules(), "II")
            .unwrap();
    let reference = modrob_lab::inprocess::track(
        &recs,
        "II",
        modrob_lab::inprocess::TrackRun {
            kind: ControllerKind::Id,
            tuning: modrob_rt::control_loop::Tuning::default(),
            plant: sim::plant::PlantConfig::nominal(&recs),
            seed: 1,
            rate_hz: RATE,
            duration_s: duration,
            motion: modrob_rt::control_loop::MotionRequest::Paper,
        },
    )
    .unwrap()
    .summary;
    let two = &report["tracking"];
    let rms2 = two["rms_all"].as_f64().unwrap();
    let max2 = two["max_all"].as_f64().unwrap();
    let cycles2 = two["cycles"].as_u64().unwrap();
    eprintln!(
        "two processes: rms {rms2:.3e} max {max2:.3e} rad over {cycles2} cycles, {misses} misses; \
         in-process: rms {:.3e} max {:.3e} over {}",
        reference.rms_all, reference.max_all, reference.cycles
    );
    // Same arm time covered; a state the controller never saw (overwritten by the next one,
    // buffer 1) is a cycle it did not compute, and a miss on the bus side.
    assert_eq!(two["duration_s"].as_f64().unwrap(), reference.duration_s);
    assert!(cycles2 <= reference.cycles && reference.cycles - cycles2 <= misses);
    // Inverse dynamics on its exact model: the paper trajectory (amplitudes up to 0.7π rad)
    // is tracked to well below a milliradian.
    assert!(
        reference.max_all < 1e-3,
        "in-process max error {}",
        reference.max_all
    );
    if misses == 0 {
        // Same plant, same law, same samples: the transport must not change a thing.
        assert!(
            (rms2 - reference.rms_all).abs() <= 1e-9 * reference.rms_all.max(1e-12) + 1e-15,
            "rms {rms2} vs {}",
            reference.rms_all
        );
    } else {
        // A held torque on a missed cycle perturbs the run: close, not equal.
        assert!(
            rms2 < 2.0 * reference.rms_all + 1e-4,
            "rms {rms2} vs {}",
            reference.rms_all
        );
        assert!(
            max2 < 2.0 * reference.max_all + 1e-3,
            "max {max2} vs {}",
            reference.max_all
        );
    }
}

#[test]
fn killed_controller_safe_stops_within_max_missed_and_resumes_only_after_enable() {
    let _serial = serial();
    use modrob_rt::payload::{ArmState, JOINT_BRAKED};
    let arm = arm("kill-ctl");
    // Slow dead-node watch: this test checks the missed-command path (25 cycles = 100 ms, so
    // a loaded machine does not stop the arm before the kill).
    let mut bus = Proc::bus(
        &arm,
        &[
            "--max-missed",
            "25",
            "--duration",
            "60",
            "--watchdog-ms",
            "100000",
        ],
    );
    let mut a = Proc::control(&arm, &["--controller", "pb", "--enable"]);
    bus.wait_event("enabled", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(800));
    a.kill9();
    let stop = bus.wait_event("safe-stop", Duration::from_secs(10));
    assert_eq!(stop["reason"], "absent", "{stop}");
    assert_eq!(stop["consecutive_missed"], 25, "{stop}");
    let stop_cycle = stop["cycle"].as_u64().unwrap();
    assert_eq!(
        stop_cycle - stop["last_fresh_cycle"].as_u64().unwrap(),
        25,
        "{stop}"
    );
    // Independently: the published state says safe stop, joints braked and still.
    let s = observe_state(&arm, Duration::from_secs(5));
    assert_eq!(s.state(), ArmState::SafeStop);
    assert!(s.seq > stop_cycle);
    for j in 0..s.n as usize {
        assert!(s.status[j] & JOINT_BRAKED != 0, "joint {j} not braked");
        assert_eq!(s.dq[j], 0.0, "joint {j} moving");
    }

    // A restarted controller without --enable does not resume the arm.
    let b = Proc::control(&arm, &["--controller", "pb"]);
    std::thread::sleep(Duration::from_millis(1500));
    b.sigterm();
    let mut b = b;
    let (code, out) = b.finish(Duration::from_secs(10));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "signal");
    assert_eq!(
        out[0]["tracking"]["cycles"], 0,
        "controller ran without enable: {out:?}"
    );
    assert_eq!(
        observe_state(&arm, Duration::from_secs(5)).state(),
        ArmState::SafeStop
    );

    // With --enable it resumes and tracks.
    let mut c = Proc::control(&arm, &["--controller", "pb", "--enable", "--duration", "1"]);
    let en = bus.wait_event("enabled", Duration::from_secs(20));
    assert!(en["cycle"].as_u64().unwrap() > stop_cycle);
    let (code, out) = c.finish(Duration::from_secs(30));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "duration");
    assert!(
        out[0]["tracking"]["max_all"].as_f64().unwrap() < 0.05,
        "{out:?}"
    );
    bus.sigterm();
    assert_eq!(bus.finish(Duration::from_secs(10)).0, 0);
}

#[test]
fn dead_controller_node_is_detected_before_max_missed() {
    let _serial = serial();
    let arm = arm("dead-ctl");
    let mut bus = Proc::bus(
        &arm,
        &[
            "--max-missed",
            "1000000",
            "--duration",
            "60",
            "--watchdog-ms",
            "5",
        ],
    );
    let mut a = Proc::control(&arm, &["--controller", "id", "--enable"]);
    bus.wait_event("enabled", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let killed = Instant::now();
    a.kill9();
    let dead = bus.wait_event("controller-dead", Duration::from_secs(10));
    let took = killed.elapsed();
    eprintln!("controller-dead reported {took:?} after kill -9: {dead}");
    assert_eq!(dead["state"], "safe-stop", "{dead}");
    let nodes = dead["nodes"].as_array().unwrap();
    assert!(
        nodes[0]
            .as_str()
            .unwrap()
            .starts_with(&format!("modrob-control-{arm}:")),
        "{dead}"
    );
    bus.sigterm();
    bus.finish(Duration::from_secs(10));
}

#[test]
fn killed_bus_is_reported_by_the_controller_and_a_new_bus_starts_clean() {
    let _serial = serial();
    let arm = arm("kill-bus");
    let mut bus = Proc::bus(&arm, &["--max-missed", "100000", "--duration", "60"]);
    let mut ctl = Proc::control(&arm, &["--controller", "id", "--enable"]);
    bus.wait_event("enabled", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let killed = Instant::now();
    bus.kill9();
    let (code, out) = ctl.finish(Duration::from_secs(10));
    eprintln!(
        "controller stopped {:?} after kill -9 of the bus: {}",
        killed.elapsed(),
        out[0]["detail"]
    );
    assert_eq!(code, 2, "{out:?}");
    assert_eq!(out[0]["exit"], "bus-dead", "{out:?}");
    assert!(out[0]["tracking"]["cycles"].as_u64().unwrap() > 0);

    // Restart on the same arm name: the stale services of the killed bus do not block it.
    let mut bus2 = Proc::bus(&arm, &["--max-missed", "100000", "--duration", "60"]);
    let mut ctl2 = Proc::control(
        &arm,
        &["--controller", "id", "--enable", "--duration", "0.5"],
    );
    bus2.wait_event("enabled", Duration::from_secs(20));
    let (code, out) = ctl2.finish(Duration::from_secs(30));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "duration");
    bus2.sigterm();
    assert_eq!(bus2.finish(Duration::from_secs(10)).0, 0);
}

#[test]
fn controller_refuses_another_assembly() {
    let _serial = serial();
    let arm = arm("mismatch");
    let mut bus = Proc::bus(&arm, &["--duration", "20"]);
    let m = modules();
    let mut ctl = Proc::spawn(&[
        "control",
        "--arm",
        &arm,
        "--modules",
        &m,
        "--assembly",
        "III",
        "--enable",
    ]);
    let (code, _) = ctl.finish(Duration::from_secs(20));
    assert_ne!(code, 0);
    bus.sigterm();
    let (_, out) = bus.finish(Duration::from_secs(10));
    assert!(out.iter().all(|v| v["event"] != "enabled"), "{out:?}");
}

/// Runs `modrob ARGS` to its end (bounded by `timeout`, then killed and the test fails),
/// returning exit code, stdout and stderr.
fn run_captured(args: &[&str], timeout: Duration) -> (i32, String, String) {
    use std::io::Read;
    use std::process::{Command, Stdio};
    let mut child = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let end = Instant::now() + timeout;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("modrob {args:?} did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    (
        status.code().unwrap_or(-1),
        t_out.join().unwrap(),
        t_err.join().unwrap(),
    )
}

#[test]
fn second_controller_is_refused_naming_the_owner_and_the_first_keeps_tracking() {
    let _serial = serial();
    let arm = arm("second");
    let mut bus = Proc::bus(&arm, &["--max-missed", "100000", "--duration", "40"]);
    let mut a = Proc::control(&arm, &["--controller", "id", "--enable", "--duration", "4"]);
    bus.wait_event("enabled", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));

    // A second controller, enabling, on the same arm: refused at once, naming the owner.
    let m = modules();
    let (code, out, err) = run_captured(
        &[
            "control",
            "--arm",
            &arm,
            "--modules",
            &m,
            "--assembly",
            "II",
            "--controller",
            "pbafc",
            "--enable",
            "--duration",
            "2",
        ],
        Duration::from_secs(20),
    );
    eprintln!("second controller: exit {code}, stderr {err:?}");
    assert_ne!(code, 0, "second controller accepted: {out}");
    assert!(
        err.contains(&format!(
            "is owned by controller id (pid {}, since bus cycle",
            a.id()
        )) && err.contains("stop it first"),
        "{err}"
    );
    let owner = bus
        .seen
        .iter()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| v["event"] == "owner")
        .expect("an owner event before the enable");
    assert_eq!(owner["pid"], a.id(), "{owner}");
    assert_eq!(owner["controller"], "id", "{owner}");
    let refused = bus.wait_event("request-refused", Duration::from_secs(10));
    assert_eq!(refused["request"], "claim", "{refused}");
    assert_eq!(refused["controller"], "pbafc", "{refused}");
    assert_eq!(refused["owner_pid"], a.id(), "{refused}");

    // The first controller never noticed: it tracks as well as alone.
    let (code, out) = a.finish(Duration::from_secs(40));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "duration", "{out:?}");
    let max = out[0]["tracking"]["max_all"].as_f64().unwrap();
    eprintln!("first controller max error {max:.3e} rad");
    assert!(max < 2e-3, "first controller's error degraded: {out:?}");
    bus.sigterm();
    let (bus_code, bus_out) = bus.finish(Duration::from_secs(10));
    assert_eq!(bus_code, 0);
    assert_eq!(
        bus_out.iter().filter(|v| v["event"] == "enabled").count(),
        1,
        "a second enable: {bus_out:?}"
    );
    let summary = bus_out.iter().find(|v| v.get("summary").is_some()).unwrap();
    assert!(
        summary["summary"]["refused_requests"].as_u64().unwrap() >= 1,
        "{summary}"
    );
}

#[test]
fn killed_owner_passes_ownership_after_dead_node_detection() {
    let _serial = serial();
    let arm = arm("takeover");
    let mut bus = Proc::bus(&arm, &["--max-missed", "100000", "--duration", "60"]);
    let mut a = Proc::control(&arm, &["--controller", "id", "--enable"]);
    let a_pid = a.id();
    bus.wait_event("enabled", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let killed = Instant::now();
    a.kill9();
    // Ownership passes on the dead-node detection, and the arm stops at once (no owner
    // commands it any more), even with a huge --max-missed.
    let released = bus.wait_event("owner-released", Duration::from_secs(10));
    eprintln!(
        "owner released {:?} after kill -9: {released}",
        killed.elapsed()
    );
    assert_eq!(released["pid"], a_pid, "{released}");
    assert_eq!(released["node_state"], "dead", "{released}");
    assert_eq!(released["state"], "safe-stop", "{released}");

    let mut c = Proc::control(&arm, &["--controller", "id", "--enable", "--duration", "1"]);
    let owner = bus.wait_event("owner", Duration::from_secs(20));
    assert_eq!(owner["pid"], c.id(), "{owner}");
    let en = bus.wait_event("enabled", Duration::from_secs(20));
    assert!(
        en["cycle"].as_u64().unwrap() >= owner["cycle"].as_u64().unwrap(),
        "{en}"
    );
    let (code, out) = c.finish(Duration::from_secs(30));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "duration", "{out:?}");
    assert!(
        out[0]["tracking"]["max_all"].as_f64().unwrap() < 0.05,
        "{out:?}"
    );
    // The new owner exited cleanly: ownership is released again ("exited", not dead).
    let released = bus.wait_event("owner-released", Duration::from_secs(10));
    assert_eq!(released["node_state"], "exited", "{released}");
    bus.sigterm();
    let (code, out) = bus.finish(Duration::from_secs(10));
    assert_eq!(code, 0);
    // The owners' last queued commands are not mistaken for a foreign publisher.
    assert!(
        out.iter().all(|v| v["event"] != "foreign-command"),
        "{out:?}"
    );
    let summary = out.iter().find(|v| v.get("summary").is_some()).unwrap();
    assert_eq!(summary["summary"]["foreign_commands"], 0, "{summary}");
}

#[test]
fn foreign_command_publisher_is_ignored_counted_and_reported_once() {
    use iceoryx2::prelude::*;
    use modrob_rt::payload::{MODE_TORQUE, TorqueCommand};
    let _serial = serial();
    let arm = arm("foreign");
    let mut bus = Proc::bus(&arm, &["--max-missed", "100000", "--duration", "40"]);
    let mut a = Proc::control(&arm, &["--controller", "id", "--enable", "--duration", "4"]);
    bus.wait_event("enabled", Duration::from_secs(20));

    // A hostile local process (this test): opens the command service with iceoryx2 directly
    // and answers every state with 40 N·m on every joint, on time.
    modrob_rt::services::quiet_iceoryx_log();
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let open = |leaf: &str| -> ServiceName {
        modrob_rt::services::service_name(&arm, leaf)
            .as_str()
            .try_into()
            .unwrap()
    };
    let cmd_svc = node
        .service_builder(&open("command"))
        .publish_subscribe::<TorqueCommand>()
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .history_size(0)
        .max_publishers(4)
        .open()
        .unwrap();
    let publisher = cmd_svc.publisher_builder().create().unwrap();
    let state_svc = node
        .service_builder(&open("state"))
        .publish_subscribe::<modrob_rt::payload::JointState>()
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .history_size(0)
        .max_publishers(4)
        .open()
        .unwrap();
    let states = state_svc
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .unwrap();
    let mut sent = 0u64;
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end {
        if let Some(s) = states.receive().unwrap() {
            let st = *s.payload();
            let mut c = TorqueCommand {
                seq: sent + 1,
                answers_seq: st.seq,
                deadline_mono_ns: st.reply_by_mono_ns,
                sent_mono_ns: modrob_rt::clock::now_ns(),
                mode: MODE_TORQUE,
                n: st.n,
                ..TorqueCommand::ZERO
            };
            c.tau[..st.n as usize].fill(40.0);
            publisher.send_copy(c).unwrap();
            sent += 1;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let my_id = format!("{:x}", publisher.id().value());
    drop(publisher);
    assert!(sent > 100, "only {sent} foreign commands sent");
    // The status service says so while the arm runs, and names the owner.
    let status = wait_for_status(&arm, Duration::from_secs(5));
    assert!(status.foreign_commands > 0, "{status:?}");
    assert_eq!(status.owner_pid, a.id(), "{status:?}");
    assert_eq!(
        modrob_rt::payload::controller_name(status.owner_controller),
        "id"
    );

    let (code, out) = a.finish(Duration::from_secs(40));
    assert_eq!(code, 0, "{out:?}");
    assert_eq!(out[0]["exit"], "duration", "{out:?}");
    let max = out[0]["tracking"]["max_all"].as_f64().unwrap();
    eprintln!("{sent} foreign commands; owner's max error {max:.3e} rad");
    assert!(max < 2e-3, "foreign commands reached the arm: {out:?}");
    bus.sigterm();
    let (bus_code, bus_out) = bus.finish(Duration::from_secs(10));
    assert_eq!(bus_code, 0);
    let reports: Vec<_> = bus_out
        .iter()
        .filter(|v| v["event"] == "foreign-command")
        .collect();
    assert_eq!(reports.len(), 1, "one report per source: {bus_out:?}");
    assert_eq!(reports[0]["publisher"], my_id.as_str(), "{}", reports[0]);
    assert_eq!(reports[0]["pid"], std::process::id(), "{}", reports[0]);
    assert!(
        reports[0]["message"]
            .as_str()
            .unwrap()
            .starts_with(&format!("foreign command publisher {my_id}")),
        "{}",
        reports[0]
    );
    let summary = bus_out.iter().find(|v| v.get("summary").is_some()).unwrap();
    let foreign = summary["summary"]["foreign_commands"].as_u64().unwrap();
    // Buffer 1 per publisher: a sample overwritten before the bus took it is not counted.
    assert!(
        foreign >= sent / 2 && foreign <= sent,
        "{foreign} counted of {sent} sent: {summary}"
    );
}

/// Waits until the bus of `arm` publishes its status (the services exist).
fn wait_for_status(arm: &str, timeout: Duration) -> modrob_rt::payload::ArmStatus {
    use iceoryx2::prelude::*;
    modrob_rt::services::quiet_iceoryx_log();
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name: ServiceName = modrob_rt::services::service_name(arm, "status")
        .as_str()
        .try_into()
        .unwrap();
    let end = Instant::now() + timeout;
    loop {
        assert!(
            Instant::now() < end,
            "no status on {arm} within {timeout:?}"
        );
        let svc = node
            .service_builder(&name)
            .publish_subscribe::<modrob_rt::payload::ArmStatus>()
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .history_size(1)
            .max_publishers(4)
            .open();
        if let Ok(svc) = svc {
            let sub = svc
                .subscriber_builder()
                .buffer_size(1)
                .history_request(1)
                .create()
                .unwrap();
            while Instant::now() < end {
                if let Some(s) = sub.receive().unwrap() {
                    return *s.payload();
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn enable_requests_from_a_process_that_does_not_own_the_arm_are_refused() {
    use iceoryx2::prelude::*;
    use modrob_rt::payload::{ArmState, OwnerRequest, REQUEST_ENABLE, split_id};
    let _serial = serial();
    let arm = arm("foreign-enable");
    let mut bus = Proc::bus(&arm, &["--duration", "30"]);
    wait_for_status(&arm, Duration::from_secs(20));
    // The bus is up and braked.
    assert_eq!(
        observe_state(&arm, Duration::from_secs(20)).state(),
        ArmState::Ready
    );

    // A local process that never claimed the arm asks to enable it, every way a controller
    // could: the enable event and an enable request on the owner service.
    modrob_rt::services::quiet_iceoryx_log();
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name = |leaf: &str| -> ServiceName {
        modrob_rt::services::service_name(&arm, leaf)
            .as_str()
            .try_into()
            .unwrap()
    };
    let enable_event = node
        .service_builder(&name("enable"))
        .event()
        .max_notifiers(4)
        .open_or_create()
        .unwrap();
    let notifier = enable_event.notifier_builder().create().unwrap();
    let owner_svc = node
        .service_builder(&name("owner"))
        .publish_subscribe::<OwnerRequest>()
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .history_size(0)
        .max_publishers(4)
        .open_or_create()
        .unwrap();
    let requests = owner_svc.publisher_builder().create().unwrap();
    for seq in 1..=20u64 {
        notifier.notify().unwrap();
        requests
            .send_copy(OwnerRequest {
                seq,
                command_publisher: split_id(requests.id().value()),
                kind: REQUEST_ENABLE,
                controller: 1,
                pid: std::process::id(),
                reserved: 0,
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        observe_state(&arm, Duration::from_secs(5)).state(),
        ArmState::Ready,
        "a process that does not own the arm enabled it"
    );
    drop(requests);
    bus.sigterm();
    let (code, out) = bus.finish(Duration::from_secs(10));
    assert_eq!(code, 0);
    assert!(out.iter().all(|v| v["event"] != "enabled"), "{out:?}");
    let refused: Vec<_> = out
        .iter()
        .filter(|v| v["event"] == "request-refused")
        .collect();
    assert_eq!(refused.len(), 1, "reported once per source: {out:?}");
    assert_eq!(refused[0]["request"], "enable", "{}", refused[0]);
    assert_eq!(refused[0]["pid"], std::process::id(), "{}", refused[0]);
    let summary = out.iter().find(|v| v.get("summary").is_some()).unwrap();
    assert!(
        summary["summary"]["refused_requests"].as_u64().unwrap() >= 10,
        "{summary}"
    );
}
