//! A spawned `modrob` process (the test crate's own binary) whose stdout lines arrive on a
//! channel: the process tests' one helper for starting, watching and stopping the real
//! binaries.

#![allow(dead_code)] // each test file uses its own subset

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use serde_json::Value;

/// The process tests of one file run one at a time: each starts two or three processes, and a
/// 2-core machine running several sets in debug builds would miss deadlines for reasons of its
/// own. (Each test binary has its own copy of this lock.)
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Takes the one-at-a-time lock of this test binary.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The bundled characterization file.
pub fn modules() -> String {
    modrob_records::default_modules().display().to_string()
}

/// An arm name unique to this test process: services of parallel test binaries never meet.
pub fn arm_name(prefix: &str, name: &str) -> String {
    format!("{prefix}{}-{name}", std::process::id())
}

/// Starts `modrob ARGS` — a `sim` serving `--socketcand 127.0.0.1:0` — and returns it with the
/// port it serves on (its "… on socketcand 127.0.0.1:PORT …" line, within 60 s).
pub fn sim_socketcand(args: &[&str]) -> (Proc, u16) {
    let mut sim = Proc::spawn(args);
    let line = sim.wait_line(Duration::from_secs(60), |l| l.contains("on socketcand"));
    let port = line
        .split("on socketcand 127.0.0.1:")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {line:?}"));
    (sim, port)
}

/// A spawned `modrob` process whose stdout lines arrive on a channel.
pub struct Proc {
    child: Child,
    lines: Receiver<String>,
    /// Lines read so far and not yet returned by `finish`.
    pub seen: Vec<String>,
}

impl Proc {
    /// Starts `modrob ARGS`, stderr inherited.
    pub fn spawn(args: &[&str]) -> Proc {
        let mut child = Command::new(env!("CARGO_BIN_EXE_modrob"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc {
            child,
            lines: rx,
            seen: Vec::new(),
        }
    }

    /// Waits for a JSON line with `"event": event`; panics after `timeout`.
    pub fn wait_event(&mut self, event: &str, timeout: Duration) -> Value {
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            let line = self.lines.recv_timeout(left).unwrap_or_else(|_| {
                panic!("no {event:?} event within {timeout:?}; saw {:?}", self.seen)
            });
            self.seen.push(line.clone());
            let v: Value = serde_json::from_str(&line).unwrap();
            if v["event"] == event {
                return v;
            }
        }
    }

    /// All remaining stdout lines until the process exits (bounded by `timeout`).
    pub fn finish(&mut self, timeout: Duration) -> (i32, Vec<Value>) {
        let end = Instant::now() + timeout;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(
                Instant::now() < end,
                "process did not exit within {timeout:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        };
        let mut out: Vec<Value> = self
            .seen
            .drain(..)
            .map(|l| serde_json::from_str(&l).unwrap())
            .collect();
        while let Ok(l) = self.lines.recv_timeout(Duration::from_millis(500)) {
            out.push(serde_json::from_str(&l).unwrap());
        }
        (status.code().unwrap_or(-1), out)
    }

    pub fn kill9(&mut self) {
        self.child.kill().unwrap(); // SIGKILL
        self.child.wait().unwrap();
    }

    pub fn sigterm(&self) {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
    }

    /// Waits for a stdout line (JSON or not) for which `pred` holds; panics after `timeout`.
    pub fn wait_line(&mut self, timeout: Duration, pred: impl Fn(&str) -> bool) -> String {
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            let line = self.lines.recv_timeout(left).unwrap_or_else(|_| {
                panic!("no matching line within {timeout:?}; saw {:?}", self.seen)
            });
            if pred(&line) {
                return line;
            }
            self.seen.push(line);
        }
    }

    /// The process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Reads the arm's published state directly over iceoryx2 (an observer independent of the
/// bus's own event lines).
pub fn observe_state(arm: &str, timeout: Duration) -> modrob_rt::payload::JointState {
    use iceoryx2::prelude::*;
    modrob_rt::services::quiet_iceoryx_log();
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name: ServiceName = modrob_rt::services::service_name(arm, "state")
        .as_str()
        .try_into()
        .unwrap();
    let svc = node
        .service_builder(&name)
        .publish_subscribe::<modrob_rt::payload::JointState>()
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .history_size(0)
        .max_publishers(4)
        .open()
        .unwrap();
    let sub = svc.subscriber_builder().buffer_size(1).create().unwrap();
    let end = Instant::now() + timeout;
    loop {
        if let Some(s) = sub.receive().unwrap() {
            return *s.payload();
        }
        assert!(Instant::now() < end, "no state on {arm} within {timeout:?}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The interface to use, or `None` (test skipped, said on stderr) without `MODROB_VCAN`.
/// Panics when the variable names an interface that does not exist.
pub fn vcan(test: &str) -> Option<String> {
    let Ok(iface) = std::env::var("MODROB_VCAN") else {
        eprintln!(
            "SKIPPED {test}: no kernel CAN interface (set MODROB_VCAN=vcan0, or run through scripts/vcan-guest)"
        );
        return None;
    };
    assert!(
        std::path::Path::new("/sys/class/net").join(&iface).exists(),
        "MODROB_VCAN={iface}, but there is no such interface"
    );
    Some(iface)
}
