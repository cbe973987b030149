//! `modrob serve --config arm.toml`: what a lab leaves running for one arm, as one supervised
//! service — the bus process (commissioning, the cyclic loop, re-commissioning when a module is
//! pulled, reset or added), the bridges the file enables (ROS 2, Foxglove, MCAP recording) —
//! with readiness, status and watchdog notifications to systemd (`Type=notify`, see
//! `data/systemd/modrob@.service`).
//!
//! **Processes.** The service is a small supervisor. The bus process is a child — this binary
//! as `modrob bus --recommission …`, exactly the command tested on its own — and so is the ROS 2
//! bridge (`modrob ros2 …`): the real-time loop keeps its own address space, signal handling,
//! memory locking and scheduling (`--rt`), and a bridge that crashes or hangs in its DDS stack
//! cannot take the loop down (the supervisor restarts it, 1 s apart). The Foxglove view and the
//! MCAP recorder are iceoryx2 observers that run as threads of the supervisor: they never
//! delay a cycle (latest value wins), and the supervisor can start, stop and move them on a
//! SIGHUP without touching the arm. If the bus process exits on its own the service exits with
//! status 1 (systemd's `Restart=` decides).
//!
//! **systemd.** `READY=1` once the arm is commissioned; `STATUS=` on every change (commissioned,
//! re-commissioning, enabled, safe stop, stopping); `WATCHDOG=1` every half `WATCHDOG_USEC`
//! while the arm's bus cycle progresses ([`progress`]: the bus process is alive and the cycle
//! counter of the status it publishes advanced within that interval — or, while the arm is
//! being commissioned, the process is alive and not stopped, for at most 120 s); a stuck bus
//! process (stopped, hung) withholds the pings — logged once as a warning, and again when it
//! progresses — so systemd's `WatchdogSec=` restarts the service; `STOPPING=1` on SIGTERM.
//!
//! **Signals.** SIGTERM (or SIGINT): the bus process is told to stop — it brings the arm to rest
//! (zero torque, CiA 402 quick stop then disable voltage, NMT pre-operational) and removes its
//! iceoryx2 services — and the service exits within 1 s (a child still alive then is killed,
//! logged as an error). SIGHUP: the file is read again; a change only the bridges see (ROS 2,
//! Foxglove, recording, controller keys) is applied at once; a change of the bus process's
//! keys (bus, timeouts, limits, arm) needs a re-commissioning: applied by restarting the bus
//! process while the arm is not enabled (no controller has it running), refused — logged, the
//! service keeps the running configuration — while it is. A file that does not check is
//! refused the same way.

mod child;
mod notify;
pub mod progress;

use std::ffi::OsString;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow};
use tracing::{error, info, warn};

use crate::cli::config::{self, ArmConfig};
use child::Child;
use notify::Notifier;
use progress::{CycleProgress, Verdict};

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// The arm's configuration file (TOML, `modrob config example`); `arm.name` and
    /// `bus.address` are required.
    #[arg(long, value_name = "FILE.toml")]
    pub config: PathBuf,
}

/// Set by SIGTERM / SIGINT.
static TERM: AtomicBool = AtomicBool::new(false);
/// Set by SIGHUP.
static HUP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_term(_: libc::c_int) {
    TERM.store(true, Ordering::Relaxed);
}
extern "C" fn on_hup(_: libc::c_int) {
    HUP.store(true, Ordering::Relaxed);
}

fn install_signal_handlers() {
    let term = on_term as extern "C" fn(libc::c_int);
    let hup = on_hup as extern "C" fn(libc::c_int);
    // SAFETY: the handlers only store to atomics (async-signal-safe).
    unsafe {
        libc::signal(libc::SIGTERM, term as libc::sighandler_t);
        libc::signal(libc::SIGINT, term as libc::sighandler_t);
        libc::signal(libc::SIGHUP, hup as libc::sighandler_t);
    }
}

/// Keys the supervisor applies itself (threads), never passed to the bus process.
const HOSTED: &[&str] = &["recording.file", "foxglove.listen"];

/// The whole time SIGTERM → exit may take; the children get this much less a margin.
const STOP_BUDGET: Duration = Duration::from_millis(900);
/// Supervisor tick.
const TICK: Duration = Duration::from_millis(10);
/// How often the bus cycle's progress is checked without a systemd watchdog.
const NO_WATCHDOG_CHECK: Duration = Duration::from_millis(500);
/// Wait before restarting a bridge that exited.
const BRIDGE_RESTART: Duration = Duration::from_secs(1);

/// What the configuration asks the service to run.
#[derive(Clone, Debug, PartialEq)]
struct Plan {
    arm: String,
    bus: Vec<OsString>,
    ros2: Option<Vec<OsString>>,
    foxglove: Option<SocketAddr>,
    record: Option<PathBuf>,
}

fn plan(cfg: &ArmConfig, verbose: u8) -> anyhow::Result<Plan> {
    let shown = cfg.path.display();
    let arm = cfg
        .get("arm.name")
        .ok_or_else(|| anyhow!("{shown}: serve needs arm.name"))?
        .to_string();
    if cfg.get("bus.address").is_none() {
        return Err(anyhow!("{shown}: serve needs bus.address"));
    }
    modrob_rt::services::validate_arm_name(&arm).with_context(|| format!("{shown}: arm.name"))?;
    let v: Vec<OsString> = (0..verbose).map(|_| OsString::from("-v")).collect();
    let mut bus = v.clone();
    bus.extend(["bus".into(), "--recommission".into()]);
    bus.extend(cfg.flags_for("bus", HOSTED, &["--recommission".into()]));
    let ros2 = cfg.is_true("ros2.enabled").then(|| {
        let mut r = v.clone();
        r.push("ros2".into());
        r.extend(cfg.flags_for("ros2", &[], &[]));
        r
    });
    let foxglove = match cfg.get("foxglove.listen") {
        Some(s) => Some(
            s.parse()
                .map_err(|e| anyhow!("{shown}: foxglove.listen = {s:?}: {e}"))?,
        ),
        None => None,
    };
    Ok(Plan {
        arm,
        bus,
        ros2,
        foxglove,
        record: cfg.get("recording.file").map(PathBuf::from),
    })
}

/// The keys whose values differ between `a` and `b`.
fn changed_keys(a: &ArmConfig, b: &ArmConfig) -> Vec<&'static str> {
    config::BINDINGS
        .iter()
        .map(|k| k.key)
        .filter(|k| a.get(k) != b.get(k))
        .collect()
}

/// The bridges that run as threads of the supervisor.
#[derive(Default)]
struct Hosted {
    view: Option<(SocketAddr, crate::foxglove::FoxgloveBridge)>,
    rec: Option<(PathBuf, crate::cli::ros2::recorder::Recorder)>,
}

impl Hosted {
    /// Starts, stops or moves the bridges to what `p` asks.
    fn apply(&mut self, p: &Plan) {
        if self.view.as_ref().map(|(a, _)| *a) != p.foxglove {
            self.view = None;
            if let Some(addr) = p.foxglove {
                match crate::foxglove::FoxgloveBridge::start(&p.arm, addr) {
                    Ok(v) => {
                        let listen = SocketAddr::new(addr.ip(), v.port());
                        info!("serve: foxglove view listening on {listen}");
                        self.view = Some((addr, v));
                    }
                    Err(e) => error!("serve: foxglove view on {addr}: {e:#}"),
                }
            }
        }
        if self.rec.as_ref().map(|(f, _)| f) != p.record.as_ref() {
            self.stop_recording();
            if let Some(path) = &p.record {
                match crate::cli::ros2::recorder::Recorder::start(&p.arm, path) {
                    Ok(r) => {
                        info!("serve: recording to {}", path.display());
                        self.rec = Some((path.clone(), r));
                    }
                    Err(e) => error!("serve: recording to {}: {e:#}", path.display()),
                }
            }
        }
    }

    fn stop_recording(&mut self) {
        if let Some((path, r)) = self.rec.take() {
            match r.finish() {
                Ok(s) => info!(
                    "serve: recorded {} ({} messages, {} joint states, {} bytes)",
                    path.display(),
                    s.messages,
                    s.joint_states,
                    s.bytes
                ),
                Err(e) => error!("serve: recording {}: {e:#}", path.display()),
            }
        }
    }
}

/// What the supervisor knows of the arm, from the bus process's events.
#[derive(Default)]
struct ArmView {
    /// `READY=1` was sent.
    ready: bool,
    /// The arm runs a controller's torques (`enabled` until a safe stop, release, shutdown or
    /// re-commissioning).
    enabled: bool,
    /// A `summary` line came (the bus process ended its loop).
    summary: bool,
}

impl ArmView {
    /// Logs one stdout line of the bus process, follows the arm's state and tells `progress`
    /// when the arm is (re-)commissioned.
    fn on_bus_line(&mut self, line: &str, n: &Notifier, progress: &mut CycleProgress) {
        let v: serde_json::Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(_) => {
                info!("bus: {line}");
                return;
            }
        };
        if v.get("summary").is_some() {
            self.summary = true;
            self.enabled = false;
            info!("bus: {line}");
            return;
        }
        let event = v.get("event").and_then(|e| e.as_str()).unwrap_or("");
        match event {
            "commissioned" => {
                self.enabled = false;
                progress.commissioned(Instant::now());
                let status = format!(
                    "commissioned: {} modules, {} joints, {} ms bus time",
                    v["modules"], v["joints"], v["bus_ms"]
                );
                info!("serve: {status} (serials {})", v["serials"]);
                if self.ready {
                    n.status(&status);
                } else {
                    n.notify(&format!("READY=1\nSTATUS={status}"));
                    self.ready = true;
                }
            }
            "re-commissioning" => {
                self.enabled = false;
                progress.commissioning(Instant::now());
                warn!(
                    "serve: the arm changed: re-commissioning (cause: {}; arm stopped: {})",
                    v["cause"].as_str().unwrap_or("?"),
                    v["stopped"].as_str().unwrap_or("?")
                );
                n.status("re-commissioning: the arm changed");
            }
            "enabled" => {
                self.enabled = true;
                info!("bus: {line}");
                n.status("running: arm enabled");
            }
            "safe-stop" | "owner-released" | "shutdown" | "controller-dead" | "arm-fault" => {
                self.enabled = false;
                warn!("bus: {line}");
                n.status(&format!("{event}: arm not enabled"));
            }
            _ => info!("bus: {line}"),
        }
    }
}

pub fn run(a: ServeArgs, verbose: u8) -> anyhow::Result<ExitCode> {
    install_signal_handlers();
    modrob_rt::services::quiet_iceoryx_log();
    let n = Notifier::from_env();
    let mut cfg = config::load(&a.config)?;
    let mut p = plan(&cfg, verbose)?;
    info!(
        "serve: arm {} from {} (pid {})",
        p.arm,
        a.config.display(),
        std::process::id()
    );
    n.status("commissioning");
    let wd = n.watchdog_interval();
    // The cycle must have advanced within one ping interval (systemd: half WatchdogSec).
    let check_every = wd.unwrap_or(NO_WATCHDOG_CHECK);
    let mut progress = CycleProgress::open(&p.arm, check_every, rate_of(&cfg))?;
    let mut bus = Child::spawn("bus", p.bus.clone())?;
    info!("serve: bus process pid {} started", bus.pid());
    progress.commissioning(Instant::now());
    let mut hosted = Hosted::default();
    hosted.apply(&p);
    let mut ros2: Option<Child> = None;
    let mut ros2_due = Instant::now();
    let mut arm = ArmView::default();
    let mut withheld = false;
    if let Some(iv) = wd {
        info!(
            "serve: systemd watchdog: WATCHDOG=1 every {} ms",
            iv.as_millis()
        );
    }
    let mut next_wd = Instant::now();
    loop {
        for line in bus.drain() {
            arm.on_bus_line(&line, &n, &mut progress);
        }
        if let Some(r) = ros2.as_mut() {
            for line in r.drain() {
                info!("ros2: {line}");
            }
        }
        if TERM.load(Ordering::Relaxed) {
            let clean = stop(&n, &mut bus, ros2.as_mut(), &mut arm, &mut progress);
            drop(ros2);
            hosted.view = None;
            hosted.stop_recording();
            info!("serve: stopped");
            return Ok(if clean {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            });
        }
        if HUP.swap(false, Ordering::Relaxed) {
            match reload(&a, verbose, &cfg, &p, &arm) {
                Err(e) => {
                    error!(
                        "serve: SIGHUP refused: {e:#}; the service keeps the running configuration"
                    );
                    n.status("SIGHUP refused: running configuration kept");
                }
                Ok((c, np)) => {
                    let keys = changed_keys(&cfg, &c);
                    if np.bus != p.bus {
                        info!(
                            "serve: SIGHUP: {} changed: restarting the bus process (re-commissioning)",
                            keys.join(", ")
                        );
                        n.status("re-commissioning: configuration changed");
                        bus.terminate();
                        if bus.wait_until(Instant::now() + STOP_BUDGET).is_none() {
                            error!(
                                "serve: the bus process did not stop within {STOP_BUDGET:?}: killed"
                            );
                        }
                        for line in bus.drain() {
                            arm.on_bus_line(&line, &n, &mut progress);
                        }
                        bus.kill();
                        if let Some(mut r) = ros2.take() {
                            r.terminate();
                            let _ = r.wait_until(Instant::now() + STOP_BUDGET);
                        }
                        progress = CycleProgress::open(&np.arm, check_every, rate_of(&c))?;
                        bus = Child::spawn("bus", np.bus.clone())?;
                        info!("serve: bus process pid {} started", bus.pid());
                        progress.commissioning(Instant::now());
                        arm.enabled = false;
                        arm.summary = false;
                    } else if np.ros2 != p.ros2 {
                        if let Some(mut r) = ros2.take() {
                            info!("serve: SIGHUP: restarting the ROS 2 bridge");
                            r.terminate();
                            let _ = r.wait_until(Instant::now() + STOP_BUDGET);
                        }
                        ros2_due = Instant::now();
                    }
                    hosted.apply(&np);
                    info!(
                        "serve: SIGHUP: configuration reloaded ({})",
                        if keys.is_empty() {
                            "no change".to_string()
                        } else {
                            format!("changed: {}", keys.join(", "))
                        }
                    );
                    cfg = c;
                    p = np;
                }
            }
        }
        if let Some(st) = bus.exited() {
            for line in bus.drain() {
                arm.on_bus_line(&line, &n, &mut progress);
            }
            error!("serve: the bus process exited on its own ({st}); stopping the service");
            n.notify(&format!("STOPPING=1\nSTATUS=bus process exited ({st})"));
            if let Some(mut r) = ros2.take() {
                r.terminate();
                let _ = r.wait_until(Instant::now() + STOP_BUDGET);
            }
            hosted.view = None;
            hosted.stop_recording();
            return Ok(ExitCode::FAILURE);
        }
        if let Some(r) = ros2.as_mut()
            && let Some(st) = r.exited()
        {
            warn!(
                "serve: the ROS 2 bridge exited ({st}); restarting it in {} s",
                BRIDGE_RESTART.as_secs()
            );
            ros2 = None;
            ros2_due = Instant::now() + BRIDGE_RESTART;
        }
        if arm.ready
            && ros2.is_none()
            && Instant::now() >= ros2_due
            && let Some(argv) = &p.ros2
        {
            match Child::spawn("ros2", argv.clone()) {
                Ok(c) => {
                    info!("serve: ROS 2 bridge pid {} started", c.pid());
                    ros2 = Some(c);
                }
                Err(e) => error!("serve: {e:#}"),
            }
            ros2_due = Instant::now() + BRIDGE_RESTART;
        }
        if Instant::now() >= next_wd {
            match progress.check(Instant::now(), bus.pid()) {
                Verdict::Healthy => {
                    if withheld {
                        info!("serve: watchdog: the bus cycle progresses again");
                        withheld = false;
                    }
                    if wd.is_some() {
                        n.notify("WATCHDOG=1");
                    }
                }
                Verdict::Stuck(why) => {
                    if !withheld {
                        warn!(
                            "serve: watchdog withheld: {why}{}",
                            if wd.is_some() {
                                " (systemd restarts the service at WatchdogSec)"
                            } else {
                                ""
                            }
                        );
                        n.status(&format!("stuck: {why}"));
                        withheld = true;
                    }
                }
            }
            next_wd = Instant::now() + check_every;
        }
        std::thread::sleep(TICK);
    }
}

/// The bus cycle rate the file sets (Hz; the flag's default 1000 when silent).
fn rate_of(cfg: &ArmConfig) -> u32 {
    cfg.get("bus.rate_hz")
        .and_then(|r| r.parse().ok())
        .unwrap_or(1000)
}

/// The new file and plan on SIGHUP, or why it is refused.
fn reload(
    a: &ServeArgs,
    verbose: u8,
    old: &ArmConfig,
    old_plan: &Plan,
    arm: &ArmView,
) -> anyhow::Result<(ArmConfig, Plan)> {
    let c = config::load(&a.config)?;
    let p = plan(&c, verbose)?;
    if p.bus != old_plan.bus && arm.enabled {
        let keys: Vec<&str> = changed_keys(old, &c)
            .into_iter()
            .filter(|k| {
                config::BINDINGS
                    .iter()
                    .any(|b| b.key == *k && b.flags.iter().any(|(s, _)| *s == "bus"))
                    && !HOSTED.contains(k)
            })
            .collect();
        return Err(anyhow!(
            "{} changed, which needs a re-commissioning, and the arm is enabled (disable it first)",
            keys.join(", ")
        ));
    }
    Ok((c, p))
}

/// SIGTERM: stops the children within [`STOP_BUDGET`]; `true` when the bus process brought
/// the arm to rest and exited cleanly.
fn stop(
    n: &Notifier,
    bus: &mut Child,
    ros2: Option<&mut Child>,
    arm: &mut ArmView,
    progress: &mut CycleProgress,
) -> bool {
    let t0 = Instant::now();
    n.notify("STOPPING=1\nSTATUS=stopping: bringing the arm to rest");
    info!("serve: SIGTERM: stopping the bus process (the arm is brought to rest)");
    let deadline = t0 + STOP_BUDGET;
    bus.terminate();
    let mut ros2 = ros2;
    if let Some(r) = ros2.as_deref_mut() {
        r.terminate();
    }
    let status = bus.wait_until(deadline);
    for line in bus.drain() {
        arm.on_bus_line(&line, n, progress);
    }
    if let Some(r) = ros2 {
        if r.wait_until(deadline).is_none() {
            error!("serve: the ROS 2 bridge did not stop within {STOP_BUDGET:?}: killed");
            r.kill();
        }
        for line in r.drain() {
            info!("ros2: {line}");
        }
    }
    match status {
        Some(s) if s.success() => {
            info!(
                "serve: arm at rest, drives disabled: the bus process exited cleanly in {} ms",
                t0.elapsed().as_millis()
            );
            true
        }
        Some(s) => {
            error!("serve: the bus process exited with {s} while stopping");
            false
        }
        None => {
            error!("serve: the bus process did not stop within {STOP_BUDGET:?}: killed");
            bus.kill();
            false
        }
    }
}
