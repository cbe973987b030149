//! `modrob bus --record FILE.mcap`: a writer thread in the bus process that observes the arm's
//! iceoryx2 services like the ROS 2 bridge does and writes the same topics and types into a
//! ROS 2 bag in MCAP. It never touches the bus cycle: the services are "latest value wins"
//! (buffer 1), so the cycle never waits for it; a state it was too slow to see is a gap in the
//! states' `seq` and is counted as dropped and reported.
//!
//! Topics: `/joint_states` (effort = commanded torque), `/modrob/commanded_torque` (effort
//! only, per command), `/diagnostics` (on change and at 1 Hz), `/modrob/events` (JSON, each
//! new bus event), `/robot_description` and `/modrob/modules` (at start and after each
//! re-commissioning).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow};
use modrob_ros2::bag::Bag;
use modrob_ros2::msg::{DiagnosticArray, Header, JointState, StringMsg, Time};
use modrob_rt::payload::{ArmHealth, ArmStatus, JointState as LoopState, TorqueCommand};
use modrob_rt::services;

use super::ActiveModel;
use super::convert::{self, BridgeNotes, Stamps};

/// What the recorder wrote.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RecordStats {
    /// The bag.
    pub path: PathBuf,
    /// `/joint_states` messages.
    pub joint_states: u64,
    /// States the recorder did not see (gaps in `seq`).
    pub dropped_states: u64,
    /// Every message.
    pub messages: u64,
    /// File size, bytes.
    pub bytes: u64,
}

/// The running recorder thread.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<anyhow::Result<RecordStats>>,
}

impl Recorder {
    /// Creates `path` and starts recording arm `arm`.
    pub fn start(arm: &str, path: &Path) -> anyhow::Result<Recorder> {
        let bag = Bag::create(path)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (arm, path, flag) = (arm.to_string(), path.to_path_buf(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("mcap-recorder".into())
            .spawn(move || record(&arm, &path, bag, &flag))
            .context("starting the recorder thread")?;
        Ok(Recorder { stop, thread })
    }

    /// Stops, finishes the file and returns what was written.
    pub fn finish(self) -> anyhow::Result<RecordStats> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .map_err(|_| anyhow!("the recorder thread panicked"))?
    }
}

fn record(arm: &str, path: &Path, mut bag: Bag, stop: &AtomicBool) -> anyhow::Result<RecordStats> {
    let (node, _) = services::create_node(&format!("modrob-record-{arm}"))?;
    let ports = services::BridgePorts::open(&node, arm)?;
    for t in ["/joint_states", "/modrob/commanded_torque"] {
        bag.add_topic::<JointState>(t)?;
    }
    bag.add_topic::<DiagnosticArray>("/diagnostics")?;
    for t in ["/modrob/events", "/robot_description", "/modrob/modules"] {
        bag.add_topic::<StringMsg>(t)?;
    }
    let stamps = Stamps::now();
    let mut stats = RecordStats {
        path: path.to_path_buf(),
        ..RecordStats::default()
    };
    let mut active: Option<ActiveModel> = None;
    let mut status: Option<ArmStatus> = None;
    let mut last_state: Option<LoopState> = None;
    let mut last_cmd: Option<TorqueCommand> = None;
    let mut health: Option<ArmHealth> = None;
    let mut last_diag = Instant::now();
    let notes = BridgeNotes::default();
    // After the bus stopped, keep draining for a moment (its last status and state).
    let mut stop_at: Option<Instant> = None;
    loop {
        if stop_at.is_none() && stop.load(Ordering::Relaxed) {
            stop_at = Some(Instant::now() + Duration::from_millis(50));
        }
        if stop_at.is_some_and(|t| Instant::now() >= t) {
            break;
        }
        let now_ns = Time::now().as_ns();
        if let Some(m) = ports.model.receive().map_err(|e| anyhow!("model: {e:?}"))?
            && active
                .as_ref()
                .is_none_or(|a| a.hash != m.payload().model_hash)
        {
            let m = ActiveModel::from_sample(arm, m.payload())?;
            bag.write(
                "/robot_description",
                &StringMsg {
                    data: modrob_model::urdf::to_urdf(&m.model, arm),
                },
                now_ns,
            )?;
            bag.write(
                "/modrob/modules",
                &convert::modules(&m.records, &m.names),
                now_ns,
            )?;
            stats.messages += 2;
            active = Some(m);
        }
        let Some(model) = &active else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        if let Some(h) = ports
            .health
            .receive()
            .map_err(|e| anyhow!("health: {e:?}"))?
        {
            health = Some(*h.payload());
        }
        if let Some(s) = ports
            .status
            .receive()
            .map_err(|e| anyhow!("status: {e:?}"))?
        {
            let s: ArmStatus = *s.payload();
            let changed = status.is_none_or(|o| {
                o.last_event != s.last_event || o.event_cycle != s.event_cycle || o.state != s.state
            });
            if changed {
                let ev = serde_json::json!({
                    "event": s.event().name(),
                    "reason": s.event().reason(),
                    "cycle": s.event_cycle,
                    "state": s.state().name(),
                    "deadline_misses": s.missed_total,
                    "safe_stops": s.safe_stops,
                });
                bag.write(
                    "/modrob/events",
                    &StringMsg {
                        data: ev.to_string(),
                    },
                    now_ns,
                )?;
                stats.messages += 1;
            }
            if changed || last_diag.elapsed() >= Duration::from_secs(1) {
                let d = convert::diagnostics(
                    arm,
                    &model.records,
                    &model.names,
                    convert::LoopView {
                        status: &s,
                        state: last_state.as_ref(),
                        health: health.as_ref(),
                    },
                    &notes,
                    &stamps,
                    Time::from_ns(now_ns),
                );
                bag.write("/diagnostics", &d, now_ns)?;
                stats.messages += 1;
                last_diag = Instant::now();
            }
            status = Some(s);
        }
        if let Some(c) = ports
            .command
            .receive()
            .map_err(|e| anyhow!("command: {e:?}"))?
        {
            let c: TorqueCommand = *c.payload();
            let n = (c.n as usize).min(model.names.len());
            let t = stamps.stamp(c.sent_mono_ns);
            bag.write(
                "/modrob/commanded_torque",
                &JointState {
                    header: Header {
                        stamp: t,
                        frame_id: String::new(),
                    },
                    name: model.names[..n].to_vec(),
                    position: Vec::new(),
                    velocity: Vec::new(),
                    effort: c.tau[..n].to_vec(),
                },
                t.as_ns(),
            )?;
            stats.messages += 1;
            last_cmd = Some(c);
        }
        if let Some(s) = ports.state.receive().map_err(|e| anyhow!("state: {e:?}"))? {
            let st: LoopState = *s.payload();
            // Cycles count from seq 0: states before the first one seen are not seen too.
            match &last_state {
                Some(prev) if st.seq > prev.seq + 1 => {
                    stats.dropped_states += st.seq - prev.seq - 1;
                }
                None => stats.dropped_states += st.seq,
                _ => {}
            }
            let msg = convert::joint_state(&model.names, &st, last_cmd.as_ref(), &stamps);
            let t = msg.header.stamp.as_ns();
            bag.write("/joint_states", &msg, t)?;
            stats.joint_states += 1;
            stats.messages += 1;
            last_state = Some(st);
            continue;
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    bag.finish()?;
    stats.bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(stats)
}
