//! `modrob ros2`: a ROS 2 node for one arm, speaking DDS/RTPS directly (`ros2-client` over
//! RustDDS; no ROS installation), fed from the arm's iceoryx2 services.
//!
//! | topic (relative to `--namespace`) | type | QoS | what |
//! |---|---|---|---|
//! | `joint_states` | `sensor_msgs/JointState` | reliable, volatile, keep-last 10 (`--sensor-qos`: best effort, keep-last 5) | names from the modules, position rad, velocity rad/s, effort = commanded torque N·m; every loop state or at `--rate` |
//! | `robot_description` | `std_msgs/String` | reliable, transient-local, keep-last 1 | the URDF of the commissioned model, again after a re-commissioning (model hash change) |
//! | `diagnostics` | `diagnostic_msgs/DiagnosticArray` | reliable, keep-last 10 | one status for the arm (`modrob/<arm>`: state, last event, deadline misses, safe stops, owner), one per module (name = module name, hardware_id = serial: NMT state, heartbeat ok/lost and age, boot-ups, EMCY count and last code/register/time; a joint's state bits), one for the bridge (refusals); 1 Hz and on change, and once more when the bus shuts down |
//! | `modrob/modules` | `std_msgs/String` (JSON) | reliable, transient-local, keep-last 1 | the module table |
//! | `joint_trajectory` (in) | `trajectory_msgs/JointTrajectory` | reliable, keep-last 10 | checked like `--trajectory FILE.csv`, forwarded to the owner's controller |
//! | `enable` (in) | `std_msgs/Bool` | reliable, keep-last 10 | `true`: enable, `false`: disable (the controller idles, the bus brakes) |
//!
//! The bridge is only an observer of the loop (plus the `trajectory` service the controller
//! polls): every iceoryx2 service is "latest value wins", so a slow, stopped or dead bridge
//! delays no cycle.

mod convert;
pub mod recorder;
mod trajectory;

use std::net::IpAddr;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow, bail};
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile};
use serde::{Serialize, de::DeserializeOwned};

use modrob_model::{Model, SynthesisOptions};
use modrob_ros2::RosMessage;
use modrob_ros2::msg::{Bool, JointTrajectory, StringMsg, Time};
use modrob_rt::payload::{
    ArmHealth, ArmStatus, JointState as LoopState, TRAJECTORY_DISABLE, TRAJECTORY_ENABLE,
    TorqueCommand, TrajectoryRequest,
};
use modrob_rt::{bus_cycle, services};
use protocol::record::ModuleRecord;

#[derive(Debug, clap::Args)]
pub struct Ros2Args {
    /// The arm's configuration file (TOML, `modrob config example`): its keys stand for flags
    /// of this command; a flag given here wins over the file.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<std::path::PathBuf>,
    /// Arm name: the iceoryx2 services are modrob/<arm>/….
    #[arg(long)]
    pub arm: String,
    /// ROS namespace of the node and its topics (`/lab1` → `/lab1/joint_states`).
    #[arg(long, default_value = "/")]
    pub namespace: String,
    /// DDS domain (ROS_DOMAIN_ID), 0..=232.
    #[arg(long, default_value_t = 0, value_parser = crate::cli::args::int::<u16>(0, 232, "D", ""))]
    pub domain_id: u16,
    /// Publish joint_states at this rate, Hz (default: every state of the loop).
    #[arg(long, value_parser = crate::cli::args::real(0.0, true, 10_000.0, "HZ", "Hz"))]
    pub rate: Option<f64>,
    /// joint_states with the ROS 2 sensor-data QoS (best effort, keep-last 5).
    #[arg(long)]
    pub sensor_qos: bool,
    /// Use only the network interfaces with these local addresses for DDS (comma-separated,
    /// e.g. `127.0.0.1`: this machine only, discovery by unicast to the loopback peers).
    #[arg(long, value_delimiter = ',')]
    pub dds_interface: Option<Vec<IpAddr>>,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM or the bus shuts down).
    #[arg(long, value_parser = crate::cli::args::secs())]
    pub duration: Option<f64>,
    /// How long to wait for the bus-cycle process's status and model at start, ms.
    #[arg(long, default_value_t = 5000, value_parser = crate::cli::args::ms(1, 3_600_000))]
    pub connect_timeout_ms: u64,
}

/// ROS 2 default QoS: reliable, volatile, keep-last 10.
fn default_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// Latched, like robot_state_publisher's robot_description: transient-local, keep-last 1.
fn latched_qos() -> QosProfile {
    default_qos()
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 })
}

/// ROS 2 sensor-data QoS: best effort, volatile, keep-last 5.
fn sensor_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_best_effort()
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 5 })
}

/// Topic `name` under namespace `ns` (`/` or `/lab1`) as an absolute ROS name: `/joint_states`,
/// `/lab1/joint_states`, `/lab1/modrob/modules` (DDS: `rt/lab1/joint_states`).
fn topic<M: RosMessage>(
    node: &Node,
    ns: &str,
    name: &str,
    qos: &QosProfile,
) -> anyhow::Result<ros2_client::dds::rustdds::Topic> {
    let full = format!("{}/{name}", ns.trim_end_matches('/'));
    let (parent, base) = full.rsplit_once('/').unwrap_or(("", name));
    let parent = if parent.is_empty() { "/" } else { parent };
    let n = Name::new(parent, base).map_err(|e| anyhow!("topic name {full:?}: {e:?}"))?;
    node.create_topic(&n, MessageTypeName::new(M::PACKAGE, M::TYPE), qos)
        .map_err(|e| anyhow!("creating topic {full:?} ({}): {e:?}", M::ROS_NAME))
}

fn publisher<M: RosMessage + Serialize>(
    node: &mut Node,
    ns: &str,
    name: &str,
    qos: QosProfile,
) -> anyhow::Result<ros2_client::dds::Publisher<M>> {
    let t = topic::<M>(node, ns, name, &qos)?;
    node.create_publisher::<M>(&t, Some(qos))
        .map_err(|e| anyhow!("publisher {name:?}: {e:?}"))
}

fn subscription<M: RosMessage + DeserializeOwned + 'static>(
    node: &mut Node,
    ns: &str,
    name: &str,
    qos: QosProfile,
) -> anyhow::Result<ros2_client::dds::Subscription<M>> {
    let t = topic::<M>(node, ns, name, &qos)?;
    node.create_subscription::<M>(&t, Some(qos))
        .map_err(|e| anyhow!("subscription {name:?}: {e:?}"))
}

/// The ROS node name for arm `arm`: `modrob_<arm>` with `-` as `_`.
fn node_name(arm: &str) -> String {
    let mut s = format!("modrob_{}", arm.replace('-', "_"));
    while s.contains("__") {
        s = s.replace("__", "_");
    }
    s.trim_end_matches('_').to_string()
}

/// How long the bridge stays after publishing its final diagnostics at the bus's shutdown
/// (reliable delivery to subscribers that lost the first send).
const SHUTDOWN_LINGER: Duration = Duration::from_millis(500);

/// Whether a module's health changed in a way diagnostics report at once (heartbeat lost or
/// back, NMT state, a new EMCY, a boot-up); ages alone do not.
fn health_changed(old: &ArmHealth, new: &ArmHealth) -> bool {
    old.n != new.n
        || old.modules().iter().zip(new.modules()).any(|(o, n)| {
            o.serial != n.serial
                || o.heartbeat_lost != n.heartbeat_lost
                || o.nmt_state != n.nmt_state
                || o.emcy_count != n.emcy_count
                || o.boot_ups != n.boot_ups
        })
}

/// The `modrob/modules` message of `records` (see `convert::modules`).
pub fn modules_message(records: &[ModuleRecord], names: &[String]) -> StringMsg {
    convert::modules(records, names)
}

/// What the bridge knows of the active model.
struct ActiveModel {
    hash: u64,
    records: Vec<ModuleRecord>,
    model: Model,
    names: Vec<String>,
}

impl ActiveModel {
    fn from_sample(arm: &str, m: &modrob_rt::payload::ArmModel) -> anyhow::Result<ActiveModel> {
        let records = m
            .records()
            .with_context(|| format!("arm {arm:?}: the model service's records"))?;
        let model = Model::from_records(&records, &SynthesisOptions::default())
            .with_context(|| format!("arm {arm:?}: synthesizing the model"))?;
        let names = modrob_model::urdf::joint_names(&model);
        Ok(ActiveModel {
            hash: m.model_hash,
            records,
            model,
            names,
        })
    }

    /// The `diagnostics` message of arm `arm` as of `view`, stamped now (periodic and final).
    fn diagnostics(
        &self,
        arm: &str,
        view: convert::LoopView<'_>,
        notes: &convert::BridgeNotes,
        stamps: &convert::Stamps,
    ) -> modrob_ros2::msg::DiagnosticArray {
        convert::diagnostics(
            arm,
            &self.records,
            &self.names,
            view,
            notes,
            stamps,
            Time::now(),
        )
    }
}

pub fn run(a: Ros2Args) -> anyhow::Result<ExitCode> {
    use std::sync::atomic::Ordering;
    services::validate_arm_name(&a.arm)?;
    services::quiet_iceoryx_log();
    bus_cycle::install_signal_handlers();
    let stop = &bus_cycle::SIGNALLED;
    let (ionode, _) = services::create_node(&services::bridge_node_name(&a.arm))?;
    let ports = services::BridgePorts::open(&ionode, &a.arm)?;

    // The bus's status and model (history 1), bounded by the connect timeout.
    let start = Instant::now();
    let timeout = Duration::from_millis(a.connect_timeout_ms);
    let (mut status, mut active) = loop {
        let s = ports
            .status
            .receive()
            .map_err(|e| anyhow!("status: {e:?}"))?;
        let m = ports.model.receive().map_err(|e| anyhow!("model: {e:?}"))?;
        if let (Some(s), Some(m)) = (s, m) {
            break (*s.payload(), ActiveModel::from_sample(&a.arm, m.payload())?);
        }
        if stop.load(Ordering::Relaxed) {
            bail!(
                "interrupted while waiting for the bus-cycle process of arm {:?}",
                a.arm
            );
        }
        if start.elapsed() > timeout {
            bail!(
                "no status and model from the bus-cycle process of arm {:?} within {} ms ({} and {})",
                a.arm,
                a.connect_timeout_ms,
                services::service_name(&a.arm, "status"),
                services::service_name(&a.arm, "model")
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    };

    let ctx = match &a.dds_interface {
        Some(addrs) => Context::from_domain_participant(
            DomainParticipantBuilder::new(a.domain_id)
                .with_only_networks(addrs.iter().copied())
                .build()
                .map_err(|e| anyhow!("DDS participant on domain {}: {e:?}", a.domain_id))?,
        ),
        None => {
            Context::with_options(ros2_client::dds::ContextOptions::new().domain_id(a.domain_id))
        }
    }
    .map_err(|e| anyhow!("ROS 2 context on domain {}: {e:?}", a.domain_id))?;
    let nn = NodeName::new(&a.namespace, &node_name(&a.arm))
        .map_err(|e| anyhow!("--namespace {:?}: {e:?}", a.namespace))?;
    let mut node = ctx
        .new_node(nn, NodeOptions::new().enable_rosout(false))
        .map_err(|e| anyhow!("creating the ROS 2 node: {e:?}"))?;

    let js_qos = if a.sensor_qos {
        sensor_qos()
    } else {
        default_qos().reliability_reliable(WhenFull::Fail)
    };
    let js_pub =
        publisher::<modrob_ros2::msg::JointState>(&mut node, &a.namespace, "joint_states", js_qos)?;
    let desc_pub =
        publisher::<StringMsg>(&mut node, &a.namespace, "robot_description", latched_qos())?;
    let diag_pub = publisher::<modrob_ros2::msg::DiagnosticArray>(
        &mut node,
        &a.namespace,
        "diagnostics",
        default_qos(),
    )?;
    let modules_pub =
        publisher::<StringMsg>(&mut node, &a.namespace, "modrob/modules", latched_qos())?;
    let traj_sub = subscription::<JointTrajectory>(
        &mut node,
        &a.namespace,
        "joint_trajectory",
        default_qos(),
    )?;
    let enable_sub = subscription::<Bool>(&mut node, &a.namespace, "enable", default_qos())?;

    let publish_model = |m: &ActiveModel| -> anyhow::Result<()> {
        let urdf = modrob_model::urdf::to_urdf(&m.model, &a.arm);
        desc_pub
            .publish(StringMsg { data: urdf })
            .map_err(|e| anyhow!("publishing robot_description: {e:?}"))?;
        modules_pub
            .publish(convert::modules(&m.records, &m.names))
            .map_err(|e| anyhow!("publishing modrob/modules: {e:?}"))?;
        Ok(())
    };
    publish_model(&active)?;
    crate::errln!(
        "ros2: arm {:?} ({} joints: {}), node {}/{} on DDS domain {}, model {:016x}",
        a.arm,
        active.names.len(),
        active.names.join(", "),
        a.namespace.trim_end_matches('/'),
        node_name(&a.arm),
        a.domain_id,
        active.hash
    );

    let stamps = convert::Stamps::now();
    let mut notes = convert::BridgeNotes::default();
    let mut last_state: Option<LoopState> = None;
    let mut health: Option<ArmHealth> = None;
    let mut last_cmd: Option<TorqueCommand> = None;
    let mut published_seq = u64::MAX;
    let mut published = 0u64;
    let mut last_diag = Instant::now() - Duration::from_secs(10);
    let mut diag_due = true;
    let mut request_seq = 0u64;
    let period = a.rate.map(|hz| Duration::from_secs_f64(1.0 / hz));
    let mut next_js = Instant::now();
    let end = a
        .duration
        .map(|d| Instant::now() + Duration::from_secs_f64(d));
    let exit = loop {
        if stop.load(Ordering::Relaxed) {
            break "stopped by signal".to_string();
        }
        if end.is_some_and(|e| Instant::now() >= e) {
            break "duration reached".to_string();
        }
        // Loop side: latest health, command, status, model, state (never blocking).
        if let Some(h) = ports
            .health
            .receive()
            .map_err(|e| anyhow!("health: {e:?}"))?
        {
            let h: ArmHealth = *h.payload();
            if health.is_none_or(|o| health_changed(&o, &h)) {
                diag_due = true;
            }
            health = Some(h);
        }
        if let Some(c) = ports
            .command
            .receive()
            .map_err(|e| anyhow!("command: {e:?}"))?
        {
            last_cmd = Some(*c.payload());
        }
        if let Some(s) = ports
            .status
            .receive()
            .map_err(|e| anyhow!("status: {e:?}"))?
        {
            let s: ArmStatus = *s.payload();
            if s.state != status.state
                || s.last_event != status.last_event
                || s.safe_stops != status.safe_stops
            {
                diag_due = true;
            }
            if s.event() == modrob_rt::ArmEvent::Shutdown {
                // The last word: what the bus saw before it stopped (a lost heartbeat, an
                // EMCY), then a bounded linger so reliable delivery can finish.
                if let Some(h) = ports
                    .health
                    .receive()
                    .map_err(|e| anyhow!("health: {e:?}"))?
                {
                    health = Some(*h.payload());
                }
                let view = convert::LoopView {
                    status: &s,
                    state: last_state.as_ref(),
                    health: health.as_ref(),
                };
                let d = active.diagnostics(&a.arm, view, &notes, &stamps);
                if let Err(e) = diag_pub.publish(d) {
                    crate::errln!("ros2: final diagnostics not sent: {e:?}");
                }
                std::thread::sleep(SHUTDOWN_LINGER);
                break format!("bus shut down at cycle {}", s.event_cycle);
            }
            status = s;
        }
        if let Some(m) = ports.model.receive().map_err(|e| anyhow!("model: {e:?}"))?
            && m.payload().model_hash != active.hash
        {
            match ActiveModel::from_sample(&a.arm, m.payload()) {
                Ok(new) => {
                    crate::errln!(
                        "ros2: arm {:?} re-commissioned: model {:016x} → {:016x}, robot_description re-published",
                        a.arm,
                        active.hash,
                        new.hash
                    );
                    active = new;
                    publish_model(&active)?;
                    diag_due = true;
                }
                Err(e) => crate::errln!("ros2: ignoring the new model: {e:#}"),
            }
        }
        let mut fresh = false;
        if let Some(s) = ports.state.receive().map_err(|e| anyhow!("state: {e:?}"))? {
            last_state = Some(*s.payload());
            fresh = true;
        }
        if let Some(st) = &last_state {
            let due = match period {
                None => fresh && st.seq != published_seq,
                Some(_) => Instant::now() >= next_js,
            };
            if due {
                if let Some(p) = period {
                    next_js += p;
                    if next_js < Instant::now() {
                        next_js = Instant::now() + p;
                    }
                }
                let msg = convert::joint_state(&active.names, st, last_cmd.as_ref(), &stamps);
                match js_pub.publish(msg) {
                    Ok(()) => published += 1,
                    Err(_) => notes.dropped += 1,
                }
                published_seq = st.seq;
            }
        }
        // ROS side: trajectories and enable/disable.
        while let Ok(Some((t, _))) = traj_sub.take() {
            let q_now = last_state.map(|s| s.q).unwrap_or_default();
            match trajectory::to_request(&t, &active.names, &active.model, active.hash, &q_now) {
                Ok(mut req) => {
                    request_seq += 1;
                    req.seq = request_seq;
                    let what = format!(
                        "request {} ({} points, {:.3} s)",
                        req.seq,
                        req.points,
                        req.t_s[req.points as usize - 1]
                    );
                    ports
                        .trajectory
                        .send_copy(req)
                        .map_err(|e| anyhow!("trajectory: {e:?}"))?;
                    crate::errln!("ros2: joint_trajectory forwarded to the controller as {what}");
                    notes.forwarded = Some(what);
                    notes.refused = None;
                }
                Err(e) => {
                    crate::errln!("ros2: refusing joint_trajectory: {e}");
                    notes.refused = Some(e);
                }
            }
            diag_due = true;
        }
        while let Ok(Some((b, _))) = enable_sub.take() {
            let mut req = TrajectoryRequest::ZERO;
            request_seq += 1;
            req.seq = request_seq;
            req.model_hash = active.hash;
            req.kind = if b.data {
                TRAJECTORY_ENABLE
            } else {
                TRAJECTORY_DISABLE
            };
            req.pid = std::process::id();
            ports
                .trajectory
                .send_copy(req)
                .map_err(|e| anyhow!("trajectory: {e:?}"))?;
            crate::errln!(
                "ros2: {} forwarded to the controller",
                if b.data { "enable" } else { "disable" }
            );
        }
        if diag_due || last_diag.elapsed() >= Duration::from_secs(1) {
            let view = convert::LoopView {
                status: &status,
                state: last_state.as_ref(),
                health: health.as_ref(),
            };
            let d = active.diagnostics(&a.arm, view, &notes, &stamps);
            // Reliable with a 100 ms wait: a stalled subscriber costs the bridge, not the loop.
            if let Err(e) = diag_pub.publish(d) {
                crate::errln!("ros2: diagnostics not sent: {e:?}");
            }
            last_diag = Instant::now();
            diag_due = false;
        }
        std::thread::sleep(Duration::from_micros(200));
    };
    crate::errln!("ros2: {exit}");
    crate::outln!(
        "{}",
        serde_json::json!({
            "exit": exit,
            "joint_states_published": published,
            "joint_states_dropped": notes.dropped,
            "trajectory_requests": request_seq,
        })
    );
    Ok(ExitCode::SUCCESS)
}
