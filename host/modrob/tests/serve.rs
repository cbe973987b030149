//! `modrob serve --config arm.toml` as a user (and systemd) runs it: the simulated arm served
//! over socketcand by `modrob sim --script` (module 8 of assembly I pulled and plugged back: two
//! re-commissionings, the second found by the bus cycle's LSS probe), a
//! fake systemd notification socket bound by the test, the journal format on stderr, SIGHUP with
//! a live change and with a refused one, SIGTERM, and nothing left behind.

use std::io::{BufRead as _, BufReader};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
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

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("modrob-serve-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Lines of a stream, with the time each arrived.
struct Lines {
    rx: Receiver<(Instant, String)>,
    seen: Vec<(Instant, String)>,
}

impl Lines {
    fn read(r: impl std::io::Read + Send + 'static) -> Lines {
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for l in BufReader::new(r).lines().map_while(Result::ok) {
                eprintln!("serve| {l}");
                if tx.send((Instant::now(), l)).is_err() {
                    break;
                }
            }
        });
        Lines {
            rx,
            seen: Vec::new(),
        }
    }

    /// Waits for a line containing `s` (among those not seen yet); panics after `timeout`.
    fn wait(&mut self, s: &str, timeout: Duration) -> String {
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            let (t, l) = self
                .rx
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("no line with {s:?} within {timeout:?}"));
            self.seen.push((t, l.clone()));
            if l.contains(s) {
                return l;
            }
        }
    }

    /// Everything until the stream closes (bounded).
    fn rest(&mut self) -> Vec<String> {
        while let Ok(x) = self.rx.recv_timeout(Duration::from_secs(2)) {
            self.seen.push(x);
        }
        self.seen.iter().map(|(_, l)| l.clone()).collect()
    }
}

/// A pipe (read end, write end) and the write end's `DEVICE:INODE`.
fn stderr_pipe() -> (std::os::fd::OwnedFd, std::os::fd::OwnedFd, String) {
    use std::os::fd::{AsRawFd as _, FromRawFd as _, OwnedFd};
    let mut fds = [0i32; 2];
    // SAFETY: pipe2(2) writes two new descriptors into `fds`, which we then own.
    let (r, w) = unsafe {
        assert_eq!(libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC), 0);
        (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1]))
    };
    // SAFETY: fstat(2) into a zeroed struct, on a descriptor we own.
    let st = unsafe {
        let mut st: libc::stat = std::mem::zeroed();
        assert_eq!(libc::fstat(w.as_raw_fd(), &mut st), 0);
        st
    };
    (r, w, format!("{}:{}", st.st_dev, st.st_ino))
}

/// Datagrams received, with their arrival time.
type Received = Arc<Mutex<Vec<(Instant, String)>>>;
/// Frames seen: arrival time, CAN id, payload.
type Seen = Arc<Mutex<Vec<(Instant, u16, Vec<u8>)>>>;

/// The datagrams a fake systemd receives on `NOTIFY_SOCKET`.
fn notify_socket(dir: &Path) -> (PathBuf, Received) {
    let path = dir.join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let got = Arc::new(Mutex::new(Vec::new()));
    let g = got.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        let end = Instant::now() + Duration::from_secs(600);
        while Instant::now() < end {
            if let Ok(n) = sock.recv(&mut buf) {
                let s = String::from_utf8_lossy(&buf[..n]).to_string();
                g.lock().unwrap().push((Instant::now(), s));
            }
        }
    });
    (path, got)
}

fn notified(got: &Received, what: &str) -> usize {
    got.lock()
        .unwrap()
        .iter()
        .filter(|(_, s)| s.lines().any(|l| l == what))
        .count()
}

/// Frames on the simulated bus, with the time they were seen.
fn observe(port: u16, stop: Arc<AtomicBool>) -> Seen {
    let frames = Arc::new(Mutex::new(Vec::new()));
    let f = frames.clone();
    let mut bus = SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
    std::thread::spawn(move || {
        let end = Instant::now() + Duration::from_secs(600);
        while Instant::now() < end && !stop.load(Ordering::Relaxed) {
            let until = bus.now() + protocol::time::Duration::from_millis(50);
            match bus.recv(until) {
                Ok(Some(fr)) => {
                    let mut v = f.lock().unwrap();
                    if v.len() < 2_000_000 {
                        v.push((Instant::now(), fr.raw_id() as u16, fr.payload().to_vec()));
                    }
                }
                Ok(None) => {}
                Err(_) => return,
            }
        }
    });
    frames
}

fn config(arm: &str, port: u16, extra: &str) -> String {
    format!(
        "[arm]\nname = \"{arm}\"\n\n[bus]\naddress = \"socketcand:127.0.0.1:{port}/can0\"\nknown = \"{}#I\"\nmax_tpdo_misses = 100\n{extra}\n\
         [timeouts]\nhost_heartbeat_ms = 5000\nheartbeat_ms = 3000\nstall_ms = 3000\nconnect_ms = 30000\n\n[controller]\nkind = \"id\"\n",
        modules()
    )
}

/// iceoryx2 services of `arm` that exist.
fn services_of(arm: &str) -> Vec<String> {
    use iceoryx2::prelude::*;
    modrob_rt::services::quiet_iceoryx_log();
    let prefix = format!("modrob/{arm}/");
    let mut out = Vec::new();
    ipc::Service::list(Config::global_config(), |s| {
        let n = s.static_details.name().as_str().to_string();
        if n.starts_with(&prefix) {
            out.push(n);
        }
        CallbackProgression::Continue
    })
    .unwrap();
    out
}

fn pid_in(line: &str) -> u32 {
    line.split("pid ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no pid in {line:?}"))
}

fn gone(pid: u32) -> bool {
    let end = Instant::now() + Duration::from_secs(5);
    while Instant::now() < end {
        match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
            Err(_) => return true,
            // A zombie is not running but still a process: wait for its reaping.
            Ok(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    false
}

#[test]
fn serve_commissions_recommissions_reloads_and_stops_the_arm() {
    let _s = serial();
    let dir = scratch("life");
    let arm = procs::arm_name("srv", "a");
    let m = modules();
    // Module 8 (chain index 8, the last of assembly I) is pulled at 25 s of bus time and plugged
    // back at 29 s: the service must be commissioned by then (a debug build on a shared 2-core
    // machine commissions in a few seconds).
    let (mut sim, port) = procs::sim_socketcand(&[
        "sim",
        "--modules",
        &m,
        "--assembly",
        "I",
        "--socketcand",
        "127.0.0.1:0",
        "--duration",
        "300",
        "--command-deadline-ms",
        "5000",
        "--script",
        "25:off:8,29:on:8",
    ]);
    let sim_t0 = Instant::now();
    let stop_obs = Arc::new(AtomicBool::new(false));
    let frames = observe(port, stop_obs.clone());
    let cfg = dir.join("arm.toml");
    std::fs::write(&cfg, config(&arm, port, "rate_hz = 250")).unwrap();
    let (sock, got) = notify_socket(&dir);
    // stderr is a pipe the test made, named in JOURNAL_STREAM as systemd names the journal's.
    let (read_end, write_end, journal_stream) = stderr_pipe();
    let mut serve: Child = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["serve", "--config"])
        .arg(&cfg)
        .env("NOTIFY_SOCKET", &sock)
        .env("WATCHDOG_USEC", "400000")
        .env("JOURNAL_STREAM", &journal_stream)
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(Stdio::from(write_end))
        .spawn()
        .unwrap();
    let mut log = Lines::read(std::fs::File::from(read_end));

    let bus_started = log.wait("serve: bus process pid", Duration::from_secs(30));
    let bus_pid = pid_in(&bus_started);
    log.wait("commissioned: 9 modules, 6 joints", Duration::from_secs(60));
    assert!(
        sim_t0.elapsed() < Duration::from_secs(24),
        "commissioned only after {:?}: the script pulls the module at 25 s",
        sim_t0.elapsed()
    );
    let end = Instant::now() + Duration::from_secs(5);
    while notified(&got, "READY=1") == 0 && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(notified(&got, "READY=1"), 1, "{:?}", got.lock().unwrap());

    // The pull: re-commissioned with 8 modules, in the log.
    let re = log.wait("the arm changed: re-commissioning", Duration::from_secs(60));
    assert!(re.contains("node 9 (serial 1009): no heartbeat"), "{re}");
    log.wait("commissioned: 8 modules", Duration::from_secs(60));
    // The re-plug: the module boots without node-ID and sends nothing, but answers the running
    // cycle's LSS probe (identify non-configured): a second re-commissioning, no SIGHUP.
    sim.wait_line(Duration::from_secs(60), |l| {
        l.contains("module 8 plugged in")
    });
    let re2 = log.wait("the arm changed: re-commissioning", Duration::from_secs(30));
    assert!(
        re2.contains("a module without node-ID answered the LSS probe"),
        "{re2}"
    );
    log.wait("commissioned: 9 modules, 6 joints", Duration::from_secs(60));
    // A SIGHUP with a changed bus key while the arm is not enabled restarts the bus process
    // (a re-commissioning of its own).
    std::fs::write(&cfg, config(&arm, port, "rate_hz = 250\nmax_missed = 500")).unwrap();
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(serve.id() as i32, libc::SIGHUP) };
    log.wait(
        "bus.max_missed changed: restarting the bus process (re-commissioning)",
        Duration::from_secs(20),
    );
    let bus_pid2 = pid_in(&log.wait("serve: bus process pid", Duration::from_secs(20)));
    assert!(gone(bus_pid), "first bus process {bus_pid} still there");
    log.wait("commissioned: 9 modules, 6 joints", Duration::from_secs(60));
    assert_eq!(notified(&got, "READY=1"), 1, "READY=1 once only");
    assert!(
        got.lock()
            .unwrap()
            .iter()
            .any(|(_, s)| s.contains("STATUS=re-commissioning")),
        "{:?}",
        got.lock().unwrap()
    );

    // A controller from the same file enables the arm.
    let cfg_s = cfg.to_str().unwrap();
    let mut control = Proc::spawn(&["control", "--config", cfg_s, "--enable", "--hold"]);
    log.wait("\"event\":\"enabled\"", Duration::from_secs(60));

    // SIGHUP with a live change: a Foxglove view starts; the arm stays enabled.
    std::fs::write(
        &cfg,
        config(&arm, port, "rate_hz = 250\nmax_missed = 500")
            + "\n[foxglove]\nlisten = \"127.0.0.1:0\"\n",
    )
    .unwrap();
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(serve.id() as i32, libc::SIGHUP) };
    log.wait(
        "foxglove view listening on 127.0.0.1:",
        Duration::from_secs(20),
    );
    log.wait(
        "configuration reloaded (changed: foxglove.listen)",
        Duration::from_secs(20),
    );

    // SIGHUP with a change that needs re-commissioning while enabled: refused, still running.
    std::fs::write(
        &cfg,
        config(&arm, port, "max_missed = 500\nrate_hz = 500")
            + "\n[foxglove]\nlisten = \"127.0.0.1:0\"\n",
    )
    .unwrap();
    // SAFETY: as above.
    unsafe { libc::kill(serve.id() as i32, libc::SIGHUP) };
    let refused = log.wait("SIGHUP refused", Duration::from_secs(20));
    assert!(
        refused.contains(
            "bus.rate_hz changed, which needs a re-commissioning, and the arm is enabled"
        ),
        "{refused}"
    );
    let w0 = notified(&got, "WATCHDOG=1");
    std::thread::sleep(Duration::from_millis(1000));
    let w1 = notified(&got, "WATCHDOG=1");
    assert!(
        w1 >= w0 + 3,
        "watchdog every 200 ms: {w0} then {w1} a second later"
    );
    assert!(serve.try_wait().unwrap().is_none(), "serve still running");

    // A stuck bus process withholds the watchdog: SIGSTOP it — the pings stop and the stall is
    // logged — then SIGCONT, and they resume. (The module and bus timeouts of this test's
    // configuration outlast the stop.)
    // SAFETY: kill(2) on the bus process serve started for this test.
    unsafe { libc::kill(bus_pid2 as i32, libc::SIGSTOP) };
    let t_stop = Instant::now();
    let withheld = log.wait(
        "serve: watchdog withheld: the bus cycle has not advanced",
        Duration::from_secs(5),
    );
    let noticed = t_stop.elapsed();
    assert!(withheld.contains(&format!("pid {bus_pid2}")), "{withheld}");
    let w_a = notified(&got, "WATCHDOG=1");
    std::thread::sleep(Duration::from_millis(600));
    let w_b = notified(&got, "WATCHDOG=1");
    assert_eq!(
        w_a, w_b,
        "WATCHDOG=1 sent while the bus process was stopped"
    );
    // SAFETY: as above.
    unsafe { libc::kill(bus_pid2 as i32, libc::SIGCONT) };
    log.wait(
        "serve: watchdog: the bus cycle progresses again",
        Duration::from_secs(5),
    );
    eprintln!("serve: a stopped bus process withheld the watchdog after {noticed:?}");
    let w_c = notified(&got, "WATCHDOG=1");
    std::thread::sleep(Duration::from_millis(1000));
    let w_d = notified(&got, "WATCHDOG=1");
    assert!(
        w_d >= w_c + 3,
        "watchdog resumed: {w_c} then {w_d} a second later"
    );

    // SIGTERM: the arm to rest, exit within 1 s.
    let t_term = Instant::now();
    // SAFETY: as above.
    unsafe { libc::kill(serve.id() as i32, libc::SIGTERM) };
    let status = loop {
        if let Some(s) = serve.try_wait().unwrap() {
            break s;
        }
        assert!(
            t_term.elapsed() < Duration::from_secs(10),
            "serve did not exit"
        );
        std::thread::sleep(Duration::from_millis(2));
    };
    let took = t_term.elapsed();
    eprintln!("serve: SIGTERM to exit {took:?}");
    assert!(status.success(), "{status:?}");
    assert!(
        took < Duration::from_secs(1),
        "SIGTERM to exit took {took:?}"
    );
    let lines = log.rest();
    assert!(
        lines
            .iter()
            .any(|l| l.contains("serve: arm at rest, drives disabled")),
        "{lines:#?}"
    );
    assert!(
        notified(&got, "STOPPING=1") >= 1,
        "{:?}",
        got.lock().unwrap()
    );
    // On the bus: every joint's drive disabled (SDO write 0x6040 = 0, or the RPDO path's
    // NMT pre-operational) after SIGTERM.
    std::thread::sleep(Duration::from_millis(300));
    stop_obs.store(true, Ordering::Relaxed);
    let after: Vec<(u16, Vec<u8>)> = frames
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, _, _)| *t >= t_term)
        .map(|(_, id, d)| (*id, d.clone()))
        .collect();
    let preop: Vec<u8> = after
        .iter()
        .filter(|(id, d)| *id == 0 && d.len() == 2 && d[0] == 0x80)
        .map(|(_, d)| d[1])
        .collect();
    assert!(
        !preop.is_empty(),
        "no NMT pre-operational after SIGTERM; frames after: {:?}",
        &after[..after.len().min(40)]
    );
    // The journal format: level prefixes, no colours.
    assert!(
        lines.iter().any(|l| l.starts_with("<6>")) && lines.iter().any(|l| l.starts_with("<4>")),
        "{lines:#?}"
    );
    assert!(
        !lines.iter().any(|l| l.contains('\u{1b}')),
        "ANSI in the log"
    );

    // The controller ends with the bus; nothing is left.
    let (code, out) = control.finish(Duration::from_secs(30));
    assert!(
        out.first()
            .is_some_and(|o| o["exit"] == "bus-shutdown" || o["exit"] == "bus-dead"),
        "control: {code} {out:?}"
    );
    assert!(gone(bus_pid2), "bus process {bus_pid2} still there");
    let left = services_of(&arm);
    assert!(left.is_empty(), "iceoryx2 services left: {left:?}");
    sim.kill9();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn serve_refuses_a_file_without_arm_or_bus_and_names_a_bad_key() {
    let dir = scratch("bad");
    let f = dir.join("arm.toml");
    std::fs::write(&f, "[bus]\nrate_hz = 500\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["serve", "--config"])
        .arg(&f)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("serve needs arm.name"), "{err}");
    std::fs::write(
        &f,
        "[arm]\nname = \"x\"\n[bus]\naddress = \"sim:#I\"\nrate_hz = 100000\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["serve", "--config"])
        .arg(&f)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("arm.toml:5:11: bus.rate_hz = 100000: ")
            && err.contains("1 <= HZ <= 10000 Hz"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
