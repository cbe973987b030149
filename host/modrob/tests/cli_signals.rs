//! SIGINT/SIGTERM end every command within 1 s, in every state (issue 13, item 4), with the real
//! binaries:
//!
//! * `modrob bus` and `modrob commission` stuck in a record upload — `modrob sim --socketcand`
//!   with a hostile module (`--jam-sdo 2`: module 2 stalls in its block upload while a jammer
//!   floods 0x582 with out-of-sequence segments; the SDO timeout and the phase bounds are set to
//!   10 minutes so that only the signal can end it): exit within 1 s, status 1, the error names
//!   the phase and says it was interrupted;
//! * `modrob bus` cycling (drives enabled, simulated CAN bus): exit within 1 s, status 0, with
//!   its summary (the arm brought to rest on the way out);
//! * `modrob control` waiting for a bus-cycle process that is not there.
//!
//! Debug builds on a shared 2-core VM: the bound is the promise (1 s); the typical is printed.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use modrob_canopen::bus::CanBus;
use modrob_canopen::bus::socketcand::SocketcandBus;

#[path = "support/procs.rs"]
mod procs;
use procs::{Proc, modules, serial};

/// A `modrob` process with stdout and stderr lines on channels.
struct Cmd {
    child: Child,
    out: Receiver<String>,
    err: Arc<Mutex<Vec<String>>>,
}

impl Cmd {
    fn spawn(args: &[&str]) -> Cmd {
        let mut child = Command::new(env!("CARGO_BIN_EXE_modrob"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, out) = channel();
        let so = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for l in BufReader::new(so).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let err = Arc::new(Mutex::new(Vec::new()));
        let se = child.stderr.take().unwrap();
        let e2 = err.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(se).lines().map_while(Result::ok) {
                eprintln!("  | {l}");
                e2.lock().unwrap().push(l);
            }
        });
        Cmd { child, out, err }
    }

    fn signal(&self, sig: i32) {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// Sends `sig`, waits at most `bound` for the exit: (status, time taken).
    fn signal_and_wait(&mut self, sig: i32, bound: Duration) -> (i32, Duration) {
        let t = Instant::now();
        self.signal(sig);
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return (s.code().unwrap_or(-1), t.elapsed());
            }
            assert!(
                t.elapsed() < bound,
                "signal {sig}: the process did not exit within {bound:?}"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn stderr(&self) -> String {
        // The reader thread may still be draining the pipe.
        std::thread::sleep(Duration::from_millis(200));
        self.err.lock().unwrap().join("\n")
    }

    fn wait_stdout(&self, timeout: Duration, pred: impl Fn(&str) -> bool) -> String {
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            let l = self
                .out
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("no matching stdout line within {timeout:?}"));
            if pred(&l) {
                return l;
            }
        }
    }
}

impl Drop for Cmd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `modrob sim --socketcand` of assembly II with module 2 hostile; its port.
fn jammed_sim() -> (Proc, u16) {
    let m = modules();
    let (sim, port) = procs::sim_socketcand(&[
        "sim",
        "--modules",
        &m,
        "--assembly",
        "II",
        "--socketcand",
        "127.0.0.1:0",
        "--duration",
        "300",
        "--jam-sdo",
        "2",
    ]);
    (sim, port)
}

/// Connects a socketcand observer and returns a flag set once the jam frames are on the bus
/// (the host is stuck in module 2's record upload).
fn jam_seen(port: u16) -> Arc<AtomicBool> {
    let seen = Arc::new(AtomicBool::new(false));
    let s2 = seen.clone();
    let mut bus = SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
    std::thread::spawn(move || {
        let end = Instant::now() + Duration::from_secs(120);
        while Instant::now() < end {
            let until = bus.now() + protocol::time::Duration::from_millis(100);
            match bus.recv(until) {
                Ok(Some(f)) if f.raw_id() == 0x582 && f.payload()[..2] == [0x05, 0xDE] => {
                    s2.store(true, Ordering::Relaxed);
                    return;
                }
                Ok(_) => {}
                Err(_) => return,
            }
        }
    });
    seen
}

fn wait_flag(f: &AtomicBool, timeout: Duration, what: &str) {
    let end = Instant::now() + timeout;
    while !f.load(Ordering::Relaxed) {
        assert!(Instant::now() < end, "{what} not within {timeout:?}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

const FOREVER: [&str; 4] = ["--phase-timeout-ms", "600000", "--sdo-timeout-ms", "600000"];

fn stuck_upload_ends_on(sig: i32, command: &str) {
    let _s = serial();
    let (_sim, port) = jammed_sim();
    let seen = jam_seen(port);
    let spec = format!("socketcand:127.0.0.1:{port}/can0");
    let arm = procs::arm_name("s", command);
    let mut args: Vec<&str> = match command {
        "bus" => vec!["bus", "--arm", &arm, "--bus", &spec, "--rate", "250"],
        _ => vec!["commission", "--bus", &spec],
    };
    args.extend(FOREVER);
    let mut p = Cmd::spawn(&args);
    wait_flag(&seen, Duration::from_secs(60), "the jammed record upload");
    // Stuck there for good (10 min bounds); let it sit a moment.
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        p.child.try_wait().unwrap().is_none(),
        "{command} ended on its own"
    );
    let (code, took) = p.signal_and_wait(sig, Duration::from_secs(1));
    eprintln!("modrob {command} stuck in a record upload: signal {sig} → exit {code} in {took:?}");
    assert_eq!(code, 1);
    let err = p.stderr();
    assert!(
        err.contains("record upload: interrupted by SIGINT/SIGTERM"),
        "stderr: {err}"
    );
}

#[test]
fn bus_stuck_in_a_jammed_record_upload_ends_on_sigterm_within_1_s() {
    stuck_upload_ends_on(libc::SIGTERM, "bus");
}

#[test]
fn bus_stuck_in_a_jammed_record_upload_ends_on_sigint_within_1_s() {
    stuck_upload_ends_on(libc::SIGINT, "bus");
}

#[test]
fn commission_stuck_in_a_jammed_record_upload_ends_on_sigint_within_1_s() {
    stuck_upload_ends_on(libc::SIGINT, "commission");
}

#[test]
fn bus_cycling_ends_on_sigint_within_1_s_with_its_summary() {
    let _s = serial();
    let arm = procs::arm_name("s", "cyc");
    let spec = format!("sim:{}#II", modules());
    let mut p = Cmd::spawn(&[
        "bus",
        "--arm",
        &arm,
        "--bus",
        &spec,
        "--rate",
        "250",
        "--duration",
        "60",
        "--command-deadline-ms",
        "1000",
        "--auto-enable",
    ]);
    p.wait_stdout(Duration::from_secs(60), |l| l.contains("\"enabled\""));
    std::thread::sleep(Duration::from_millis(300));
    let (code, took) = p.signal_and_wait(libc::SIGINT, Duration::from_secs(1));
    eprintln!("modrob bus cycling: SIGINT → exit {code} in {took:?}");
    assert_eq!(code, 0);
    let summary = p.wait_stdout(Duration::from_secs(5), |l| l.contains("\"summary\""));
    assert!(summary.contains("\"final_state\""), "{summary}");
}

#[test]
fn control_waiting_for_its_bus_ends_on_sigterm_within_1_s() {
    let _s = serial();
    let arm = procs::arm_name("s", "ctl");
    let mut p = Cmd::spawn(&[
        "control",
        "--arm",
        &arm,
        "--controller",
        "id",
        "--connect-timeout-ms",
        "60000",
    ]);
    std::thread::sleep(Duration::from_millis(1500));
    assert!(
        p.child.try_wait().unwrap().is_none(),
        "control ended on its own"
    );
    let (code, took) = p.signal_and_wait(libc::SIGTERM, Duration::from_secs(1));
    eprintln!("modrob control waiting for the bus: SIGTERM → exit {code} in {took:?}");
    assert_eq!(code, 1);
    let err = p.stderr();
    assert!(
        err.contains("interrupted by SIGINT/SIGTERM"),
        "stderr: {err}"
    );
}

/// The phase bounds hold in wall time too (socketcand): with the SDO timeout at 10 minutes, the
/// jammed upload ends at its 300 ms bound, naming the phase and the node.
#[test]
fn commission_phase_bound_ends_a_jammed_upload_in_wall_time() {
    let _s = serial();
    let (_sim, port) = jammed_sim();
    let spec = format!("socketcand:127.0.0.1:{port}/can0");
    let t = Instant::now();
    let mut p = Cmd::spawn(&[
        "commission",
        "--bus",
        &spec,
        "--phase-timeout-ms",
        "300",
        "--sdo-timeout-ms",
        "600000",
    ]);
    let code = loop {
        if let Some(s) = p.child.try_wait().unwrap() {
            break s.code().unwrap_or(-1);
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "commission did not end"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    eprintln!(
        "modrob commission, jammed upload, 300 ms bound: exit {code} after {:?}",
        t.elapsed()
    );
    assert_eq!(code, 1);
    let err = p.stderr();
    assert!(
        err.contains(
            "record upload: record upload of node 2 (serial 1002) did not end within its bound of 300 ms"
        ),
        "stderr: {err}"
    );
}

#[test]
fn sim_serving_socketcand_ends_on_sigterm_within_1_s() {
    let _s = serial();
    let (mut sim, _port) = jammed_sim();
    let t = Instant::now();
    sim.sigterm();
    let (code, _) = sim.finish(Duration::from_secs(1));
    eprintln!(
        "modrob sim --socketcand: SIGTERM → exit {code} in {:?}",
        t.elapsed()
    );
}
