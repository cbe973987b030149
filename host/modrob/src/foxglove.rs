//! The live Foxglove view of one arm (`modrob bus --foxglove 127.0.0.1:PORT`): a bridge thread
//! that reads the arm's iceoryx2 services like any other viewer and serves them to the Foxglove
//! app over the Foxglove WebSocket protocol (`foxglove.sdk.v1`, the `foxglove` SDK's server; the successor of `foxglove.websocket.v1`, same messages).
//!
//! Outside the real-time path: the bridge has its own iceoryx2 node and subscribers
//! ([`modrob_rt::services::ViewPorts`]: buffer 1, safe overflow), polled at [`VIEW_HZ`]; the bus
//! cycle never waits for it — a slow or stopped bridge only misses samples. The WebSocket server
//! runs on the SDK's own tokio runtime.
//!
//! Channels (JSON encoding, each with a JSON Schema), all in SI units:
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/joint_states` | `sensor_msgs/msg/JointState` | URDF joint names, position (rad, m), velocity (rad/s, m/s), effort = the last commanded torque (N·m, N; empty before the first command) |
//! | `/modrob/torques` | `modrob.Torques` | the owning controller's commanded torques, the cycle they answer, the mode |
//! | `/tf` | `foxglove.FrameTransforms` (protobuf) | parent link → child link of every moving URDF joint at the measured q: the 3D panel moves the URDF with it |
//! | `/robot_description` | `std_msgs/msg/String` | the URDF of the model synthesized from the records on the model service, re-sent every second and after a re-commissioning (also the `/robot_description` parameter) |
//! | `/modrob/modules` | `modrob.Modules` | the module table: chain position, name, serial, kind, vendor/product/revision |
//! | `/modrob/status` | `modrob.Status` | arm state, cycles, deadline misses, safe stops, owner, last event |

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, anyhow};
use foxglove::schemas::{FrameTransform, FrameTransforms, Quaternion, Vector3};
use foxglove::websocket::{
    AnyClient, Capability, GetParametersResponder, Parameter, ParameterHandler,
    SetParametersResponder,
};
use foxglove::{ChannelBuilder, Context as FoxContext, RawChannel, Schema, WebSocketServer};
use serde_json::json;

use modrob_model::urdf::{UrdfJoint, UrdfOptions, to_urdf_with, urdf_joints};
use modrob_model::{Model, SynthesisOptions};
use modrob_rt::payload::{ArmModel, ArmStatus, JointState, TorqueCommand, controller_name};
use modrob_rt::services::{ViewPorts, create_node, service_name};
use protocol::record::{JointType, ModuleBody, ModuleRecord};

/// How often the bridge polls the arm's services and sends what is new, Hz.
pub const VIEW_HZ: u32 = 50;
/// How often the latched channels (`/robot_description`, `/modrob/modules`) are sent again for
/// clients that subscribed after the last send, s.
const RELATCH_S: f64 = 1.0;

/// The running bridge; dropping it stops the thread (within one poll period) and the server.
pub struct FoxgloveBridge {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    port: u16,
}

impl FoxgloveBridge {
    /// Starts the WebSocket server on `addr` and the bridge thread of `arm`. Fails, naming the
    /// address, if the server cannot listen there.
    pub fn start(arm: &str, addr: SocketAddr) -> anyhow::Result<FoxgloveBridge> {
        let ctx = FoxContext::new();
        let urdf = Arc::new(Mutex::new(None::<String>));
        let server = WebSocketServer::new()
            .name(format!("modrob {arm}"))
            .bind(addr.ip().to_string(), addr.port())
            .context(&ctx)
            .capabilities([Capability::Parameters])
            .parameter_handler(Arc::new(UrdfParameter(urdf.clone())))
            .start_blocking()
            .map_err(|e| anyhow!("--foxglove {addr}: cannot start the WebSocket server: {e}"))?;
        let port = server.port();
        let channels = Channels::new(&ctx)?;
        let stop = Arc::new(AtomicBool::new(false));
        let arm = arm.to_string();
        let thread = std::thread::Builder::new()
            .name("foxglove".into())
            .spawn({
                let stop = stop.clone();
                move || {
                    // The context holds the channels and the server's sink: it lives as long
                    // as the bridge.
                    let _ctx = ctx;
                    if let Err(e) = bridge(&arm, &channels, &urdf, &server, &stop) {
                        crate::errln!("foxglove bridge of arm {arm}: {e:#}; the view stops");
                    }
                    server.stop().wait_blocking();
                }
            })
            .context("spawning the foxglove bridge thread")?;
        Ok(FoxgloveBridge {
            stop,
            thread: Some(thread),
            port,
        })
    }

    /// The port the server listens on (the one asked for, or the one chosen for port 0).
    pub fn port(&self) -> u16 {
        self.port
    }
}

impl Drop for FoxgloveBridge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Answers `getParameters` with `/robot_description` (the URDF), as a ROS 2 robot_state_publisher
/// would: Foxglove's URDF layer can load it from there.
struct UrdfParameter(Arc<Mutex<Option<String>>>);

const URDF_PARAMETER: &str = "/robot_description";

impl ParameterHandler for UrdfParameter {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        let wanted = names.is_empty() || names.iter().any(|n| n == URDF_PARAMETER);
        let urdf = self.0.lock().map(|u| u.clone()).unwrap_or(None);
        let out = match urdf {
            Some(u) if wanted => vec![Parameter::string(URDF_PARAMETER, u)],
            _ => Vec::new(),
        };
        responder.respond(out);
    }

    fn set(
        &self,
        _client: AnyClient,
        _parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        // Read-only: nothing is applied.
        responder.respond(Vec::new());
    }
}

struct Channels {
    joint_states: Arc<RawChannel>,
    torques: Arc<RawChannel>,
    tf: foxglove::Channel<FrameTransforms>,
    robot_description: Arc<RawChannel>,
    modules: Arc<RawChannel>,
    status: Arc<RawChannel>,
}

fn json_channel(
    ctx: &Arc<FoxContext>,
    topic: &str,
    schema_name: &str,
    schema: serde_json::Value,
) -> anyhow::Result<Arc<RawChannel>> {
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(
            schema_name,
            "jsonschema",
            schema.to_string().into_bytes(),
        ))
        .build_raw()
        .map_err(|e| anyhow!("foxglove channel {topic}: {e}"))
}

impl Channels {
    fn new(ctx: &Arc<FoxContext>) -> anyhow::Result<Channels> {
        let num_array = json!({"type": "array", "items": {"type": "number"}});
        let stamp = json!({"type": "object", "properties": {
            "sec": {"type": "integer"}, "nsec": {"type": "integer"}}});
        Ok(Channels {
            joint_states: json_channel(
                ctx,
                "/joint_states",
                "sensor_msgs/msg/JointState",
                json!({"type": "object", "properties": {
                    "header": {"type": "object", "properties": {
                        "stamp": stamp, "frame_id": {"type": "string"}}},
                    "name": {"type": "array", "items": {"type": "string"}},
                    "position": num_array, "velocity": num_array, "effort": num_array,
                    "seq": {"type": "integer"}, "t_s": {"type": "number"}, "arm_state": {"type": "string"}}}),
            )?,
            torques: json_channel(
                ctx,
                "/modrob/torques",
                "modrob.Torques",
                json!({"type": "object", "properties": {
                    "name": {"type": "array", "items": {"type": "string"}},
                    "tau": num_array, "answers_seq": {"type": "integer"},
                    "mode": {"type": "integer"}, "compute_us": {"type": "number"}}}),
            )?,
            tf: ChannelBuilder::new("/tf")
                .context(ctx)
                .build::<FrameTransforms>(),
            robot_description: json_channel(
                ctx,
                "/robot_description",
                "std_msgs/msg/String",
                json!({"type": "object", "properties": {"data": {"type": "string"}}}),
            )?,
            modules: json_channel(
                ctx,
                "/modrob/modules",
                "modrob.Modules",
                json!({"type": "object", "properties": {
                    "model_hash": {"type": "string"},
                    "modules": {"type": "array", "items": {"type": "object", "properties": {
                        "position": {"type": "integer"}, "name": {"type": "string"},
                        "serial": {"type": "integer"}, "kind": {"type": "string"},
                        "vendor_id": {"type": "integer"}, "product_code": {"type": "integer"},
                        "revision": {"type": "integer"}}}}}}),
            )?,
            status: json_channel(
                ctx,
                "/modrob/status",
                "modrob.Status",
                json!({"type": "object", "properties": {
                    "assembly": {"type": "string"}, "state": {"type": "string"},
                    "dof": {"type": "integer"}, "cycles": {"type": "integer"},
                    "deadline_misses": {"type": "integer"}, "safe_stops": {"type": "integer"},
                    "owner": {"type": "string"}, "last_event": {"type": "string"},
                    "period_ms": {"type": "number"}}}),
            )?,
        })
    }
}

/// What the bridge knows of the arm's model: from the last `ArmModel` sample.
struct View {
    hash: u64,
    urdf: String,
    joints: Vec<UrdfJoint>,
    kinds: Vec<JointType>,
    /// `(p, γ)` of each D-H row: the moving joints' transforms.
    rows: Vec<(f64, f64)>,
    modules: serde_json::Value,
}

impl View {
    fn new(m: &ArmModel) -> anyhow::Result<View> {
        let records = m
            .records()
            .context("decoding the model service's records")?;
        let model = Model::from_records(&records, &SynthesisOptions::default())
            .context("synthesizing the model service's records")?;
        let urdf = to_urdf_with(
            &model,
            &UrdfOptions {
                name: "modrob".into(),
                placeholder_velocity_limit: Some(
                    modrob_records::characterization::DEFAULT_VELOCITY_LIMIT,
                ),
            },
        );
        Ok(View {
            hash: m.model_hash,
            urdf,
            joints: urdf_joints(&model),
            kinds: model.dh().iter().map(|r| r.joint).collect(),
            rows: model.dh().iter().map(|r| (r.p, r.gamma)).collect(),
            modules: json!({
                "model_hash": format!("{:016x}", m.model_hash),
                "modules": records.iter().enumerate().map(module_row).collect::<Vec<_>>(),
            }),
        })
    }

    fn names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }
}

fn module_row((i, r): (usize, &ModuleRecord)) -> serde_json::Value {
    let kind = match r.body {
        ModuleBody::Joint(_) => "joint",
        ModuleBody::Link(_) => "link",
        ModuleBody::EndEffector(_) => "end-effector",
    };
    json!({
        "position": i + 1,
        "name": protocol::record::printable(&r.name).to_string(),
        "serial": r.identity.serial,
        "kind": kind,
        "vendor_id": r.identity.vendor_id,
        "product_code": r.identity.product_code,
        "revision": r.identity.revision,
    })
}

fn stamp(ns: u64) -> serde_json::Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

fn log_json(ch: &RawChannel, v: &serde_json::Value) {
    ch.log(v.to_string().as_bytes());
}

/// The latest sample of `sub`, or `None` when nothing new arrived.
macro_rules! latest {
    ($sub:expr, $what:literal) => {{
        let mut last = None;
        while let Some(s) = $sub
            .receive()
            .map_err(|e| anyhow!(concat!($what, ": {:?}"), e))?
        {
            last = Some(*s.payload());
        }
        last
    }};
}

fn bridge(
    arm: &str,
    ch: &Channels,
    urdf: &Mutex<Option<String>>,
    server: &foxglove::WebSocketServerHandle,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let (node, _) = create_node(&format!("modrob-foxglove-{arm}"))?;
    let ports = ViewPorts::open(&node, arm)
        .with_context(|| format!("opening the services {}", service_name(arm, "*")))?;
    let period = Duration::from_secs_f64(1.0 / f64::from(VIEW_HZ));
    let mut view: Option<View> = None;
    let mut last_cmd: Option<TorqueCommand> = None;
    let mut last_status: Option<ArmStatus> = None;
    let mut last_relatch: Option<Instant> = None;
    let mut model_error: Option<String> = None;
    while !stop.load(Ordering::Relaxed) {
        let started = Instant::now();
        if let Some(m) = latest!(ports.model, "model")
            && view.as_ref().is_none_or(|v| v.hash != m.model_hash)
        {
            match View::new(&m) {
                Ok(v) => {
                    if let Ok(mut u) = urdf.lock() {
                        *u = Some(v.urdf.clone());
                    }
                    server.publish_parameter_values(vec![Parameter::string(
                        URDF_PARAMETER,
                        v.urdf.clone(),
                    )]);
                    view = Some(v);
                    last_relatch = None;
                    model_error = None;
                }
                Err(e) => {
                    let msg = format!("{e:#}");
                    if model_error.as_deref() != Some(msg.as_str()) {
                        crate::errln!("foxglove bridge of arm {arm}: {msg}");
                    }
                    model_error = Some(msg);
                }
            }
        }
        if let Some(s) = latest!(ports.status, "status") {
            last_status = Some(s);
            log_json(&ch.status, &status_json(&s));
        }
        if let Some(c) = latest!(ports.command, "command") {
            last_cmd = Some(c);
            if let Some(v) = &view {
                let n = (c.n as usize).min(c.tau.len());
                log_json(
                    &ch.torques,
                    &json!({
                        "name": v.names(), "tau": &c.tau[..n], "answers_seq": c.answers_seq,
                        "mode": c.mode, "compute_us": c.compute_ns as f64 / 1e3,
                    }),
                );
            }
        }
        if let (Some(s), Some(v)) = (latest!(ports.state, "state"), &view) {
            publish_state(ch, v, &s, last_cmd.as_ref());
        }
        if let Some(v) = &view
            && last_relatch.is_none_or(|t| t.elapsed().as_secs_f64() >= RELATCH_S)
        {
            log_json(&ch.robot_description, &json!({"data": v.urdf}));
            log_json(&ch.modules, &v.modules);
            if let Some(s) = &last_status {
                log_json(&ch.status, &status_json(s));
            }
            last_relatch = Some(Instant::now());
        }
        std::thread::sleep(period.saturating_sub(started.elapsed()));
    }
    Ok(())
}

fn publish_state(ch: &Channels, v: &View, s: &JointState, cmd: Option<&TorqueCommand>) {
    let n = (s.n as usize).min(s.q.len()).min(v.joints.len());
    let effort: &[f64] = match cmd {
        Some(c) if c.n as usize == n => &c.tau[..n],
        _ => &[],
    };
    let ns = unix_ns();
    log_json(
        &ch.joint_states,
        &json!({
            "header": {"stamp": stamp(ns), "frame_id": ""},
            "name": &v.names()[..n],
            "position": &s.q[..n],
            "velocity": &s.dq[..n],
            "effort": effort,
            "seq": s.seq,
            "t_s": s.t_ns as f64 / 1e9,
            "arm_state": s.state().name(),
        }),
    );
    let ts = foxglove::schemas::Timestamp::new(
        u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
        (ns % 1_000_000_000) as u32,
    );
    let transforms = (0..n)
        .map(|k| {
            let (p, gamma) = v.rows[k];
            let (z, theta) = match v.kinds[k] {
                JointType::Revolute => (-p, gamma + s.q[k]),
                JointType::Prismatic => (-p + s.q[k], gamma),
            };
            FrameTransform {
                timestamp: Some(ts),
                parent_frame_id: v.joints[k].parent.clone(),
                child_frame_id: v.joints[k].child.clone(),
                translation: Some(Vector3 { x: 0.0, y: 0.0, z }),
                rotation: Some(Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: (theta / 2.0).sin(),
                    w: (theta / 2.0).cos(),
                }),
            }
        })
        .collect();
    ch.tf.log(&FrameTransforms { transforms });
}

fn status_json(s: &ArmStatus) -> serde_json::Value {
    json!({
        "assembly": s.assembly(),
        "state": s.state().name(),
        "dof": s.dof,
        "cycles": s.cycles,
        "deadline_misses": s.missed_total,
        "safe_stops": s.safe_stops,
        "owner": if s.owner_pid != 0 {
            format!("{} (pid {})", controller_name(s.owner_controller), s.owner_pid)
        } else {
            String::new()
        },
        "last_event": s.event().name(),
        "period_ms": s.period_ns as f64 / 1e6,
    })
}
