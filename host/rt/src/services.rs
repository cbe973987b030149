//! iceoryx2 service names and port setup for one arm.
//!
//! Services (all `ipc::Service`, names carry the arm so two arms run side by side):
//!
//! | service | pattern | writer → reader | QoS |
//! |---|---|---|---|
//! | `modrob/<arm>/state` | pub/sub [`JointState`] | bus → controller | buffer 1, safe overflow |
//! | `modrob/<arm>/command` | pub/sub [`TorqueCommand`] | controller → bus | buffer 1, safe overflow |
//! | `modrob/<arm>/status` | pub/sub [`ArmStatus`] | bus → anyone | buffer 1, history 1 |
//! | `modrob/<arm>/model` | pub/sub [`ArmModel`] | bus → anyone | buffer 1, history 1: the records of the active model |
//! | `modrob/<arm>/health` | pub/sub [`ArmHealth`] | bus → anyone | buffer 1, history 1: per module NMT state, heartbeat, EMCY, with each status |
//! | `modrob/<arm>/owner` | pub/sub [`OwnerRequest`] | controller → bus | buffer 1: claim the arm, enable it ([`super::owner`]) |
//! | `modrob/<arm>/wake` | event | bus → controller | "new state" |
//! | `modrob/<arm>/trajectory` | pub/sub [`TrajectoryRequest`] | bridge → controller | buffer 1: a new motion, enable or disable, polled by the owner's controller |
//!
//! "Latest value wins" everywhere (buffer 1 + safe overflow, per publisher): a slow reader
//! never sees an old sample after a newer one and never blocks the writer.
//!
//! Every pub/sub service admits at most [`MAX_PUBLISHERS`] publishers. The bus accepts
//! commands and enable requests from the owner's publishers only (sample origin, see
//! [`super::owner`]); a sample from any other publisher is dropped, counted and reported.

use core::time::Duration;

use anyhow::{anyhow, bail};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::payload::{
    ArmHealth, ArmModel, ArmStatus, JointState, OwnerRequest, TorqueCommand, TrajectoryRequest,
};

/// Publishers per pub/sub service (the owner, a refused or starting controller, observers).
pub const MAX_PUBLISHERS: usize = 4;

/// Longest arm name, bytes.
pub const MAX_ARM_NAME: usize = 64;

/// Checks an arm name: 1..=64 bytes of `[A-Za-z0-9_-]`.
pub fn validate_arm_name(arm: &str) -> anyhow::Result<()> {
    if arm.is_empty() || arm.len() > MAX_ARM_NAME {
        bail!(
            "arm name {arm:?}: must be 1..={MAX_ARM_NAME} bytes, is {}",
            arm.len()
        );
    }
    if let Some((i, c)) = arm
        .char_indices()
        .find(|(_, c)| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        bail!("arm name {arm:?}: character {c:?} at byte {i} is not one of [A-Za-z0-9_-]");
    }
    Ok(())
}

/// `modrob/<arm>/<leaf>`.
pub fn service_name(arm: &str, leaf: &str) -> String {
    format!("modrob/{arm}/{leaf}")
}

/// Node name of the bus-cycle process of `arm`.
pub fn bus_node_name(arm: &str) -> String {
    format!("modrob-bus-{arm}")
}

/// Node name of the controller process of `arm`.
pub fn control_node_name(arm: &str) -> String {
    format!("modrob-control-{arm}")
}

/// Quiets iceoryx2's own logging to errors unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_iceoryx_log() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Creates the node `name` (signal handling left to the caller) and removes the resources of
/// dead nodes (a crashed earlier run) first. Returns the node and how many dead nodes were
/// cleaned up.
pub fn create_node(name: &str) -> anyhow::Result<(Node<ipc::Service>, u64)> {
    let node_name = NodeName::new(name).map_err(|e| anyhow!("node name {name:?}: {e:?}"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("creating iceoryx2 node {name:?}: {e:?}"))?;
    let cleaned = node.try_cleanup_dead_nodes();
    Ok((node, cleaned.cleanups))
}

/// One dead node found by [`find_dead_nodes`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DeadNode {
    /// Node name (empty if its details were unreadable).
    pub name: String,
    /// Process id it had.
    pub pid: i64,
    /// Whether its stale resources were removed.
    pub cleaned: bool,
}

/// Lists the nodes named exactly `wanted` whose process died (iceoryx2 dead-node detection),
/// removing their stale resources. Allocates: call it off the real-time path.
pub fn find_dead_nodes(wanted: &str) -> anyhow::Result<Vec<DeadNode>> {
    use iceoryx2::node::NodeView;
    let mut found = Vec::new();
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let (name, pid) = match view.details() {
                Some(d) => (
                    d.name().as_str().to_string(),
                    i64::from(d.process_id().value()),
                ),
                None => (String::new(), -1),
            };
            if name == wanted {
                let cleaned = view.try_remove_stale_resources().is_ok();
                found.push(DeadNode { name, pid, cleaned });
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("listing iceoryx2 nodes: {e:?}"))?;
    Ok(found)
}

/// Number of live nodes named exactly `name`.
pub fn alive_count(name: &str) -> anyhow::Result<usize> {
    use iceoryx2::node::NodeView;
    let mut count = 0;
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = &state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == name)
        {
            count += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("listing iceoryx2 nodes: {e:?}"))?;
    Ok(count)
}

/// Whether a live node named exactly `name` exists.
pub fn node_alive(name: &str) -> anyhow::Result<bool> {
    Ok(alive_count(name)? > 0)
}

/// Liveness of one node ([`scan_nodes`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Liveness {
    /// Its process runs.
    Alive,
    /// Its process died (resources removed if possible).
    Dead,
    /// Not listed: it exited cleanly (or never existed).
    Gone,
}

/// One pass over the iceoryx2 nodes: the dead nodes named exactly `dead_named` (their stale
/// resources removed) and the liveness of node `watch`. Allocates: call it off the
/// real-time path.
pub fn scan_nodes(
    dead_named: &str,
    watch: Option<u128>,
) -> anyhow::Result<(Vec<DeadNode>, Option<Liveness>)> {
    use iceoryx2::node::NodeView;
    let mut found = Vec::new();
    let mut watched = watch.map(|_| Liveness::Gone);
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        match state {
            NodeState::Alive(view) => {
                if watch == Some(view.id().value()) {
                    watched = Some(Liveness::Alive);
                }
            }
            NodeState::Dead(view) => {
                let is_watched = watch == Some(view.id().value());
                let (name, pid) = match view.details() {
                    Some(d) => (
                        d.name().as_str().to_string(),
                        i64::from(d.process_id().value()),
                    ),
                    None => (String::new(), -1),
                };
                if name == dead_named || is_watched {
                    let cleaned = view.try_remove_stale_resources().is_ok();
                    if name == dead_named {
                        found.push(DeadNode { name, pid, cleaned });
                    }
                }
                if is_watched {
                    watched = Some(Liveness::Dead);
                }
            }
            // Not ours to judge (another user's node, or unreadable): treat the watched node
            // as alive so ownership never passes on a doubt.
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => {
                if watch == Some(id.value()) {
                    watched = Some(Liveness::Alive);
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow!("listing iceoryx2 nodes: {e:?}"))?;
    Ok((found, watched))
}

/// The node of publisher `publisher` on service `f`, from the service's own registry
/// (`None` if no such publisher is connected).
pub fn publisher_node<T: ZeroCopySend + core::fmt::Debug + 'static>(
    f: &PubSubFactory<T>,
    publisher: u128,
) -> Option<u128> {
    use iceoryx2::service::port_factory::PortFactory;
    let mut node = None;
    f.dynamic_config().list_publishers(|d| {
        if d.publisher_id.value() == publisher {
            node = Some(d.node_id.value());
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    node
}

/// The process id of the node that publisher `publisher` on `f` belongs to.
pub fn publisher_node_pid<T: ZeroCopySend + core::fmt::Debug + 'static>(
    f: &PubSubFactory<T>,
    publisher: u128,
) -> Option<(u128, u32)> {
    use iceoryx2::service::port_factory::PortFactory;
    let mut out = None;
    f.dynamic_config().list_publishers(|d| {
        if d.publisher_id.value() == publisher {
            out = d
                .node_id
                .pid::<ipc::Service>()
                .ok()
                .and_then(|p| u32::try_from(p.value()).ok())
                .map(|pid| (d.node_id.value(), pid));
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    out
}

/// Retries `f` for up to ~1 s: opening a service races with a peer creating it or with the
/// cleanup of a dead node (iceoryx2 #1578, `ServiceInCorruptedState`/`IsMarkedForDestruction`).
fn retry<T, E: core::fmt::Debug>(
    what: &str,
    mut f: impl FnMut() -> Result<T, E>,
) -> anyhow::Result<T> {
    let mut last = None;
    for _ in 0..50 {
        match f() {
            Ok(v) => return Ok(v),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Err(anyhow!("{what}: {:?}", last))
}

type Pub<T> = Publisher<ipc::Service, T, ()>;
type Sub<T> = Subscriber<ipc::Service, T, ()>;
pub type PubSubFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn pubsub<T: ZeroCopySend + core::fmt::Debug + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    history: usize,
) -> anyhow::Result<PubSubFactory<T>> {
    let sn: ServiceName = name
        .try_into()
        .map_err(|e| anyhow!("service name {name:?}: {e:?}"))?;
    retry(&format!("opening service {name:?}"), || {
        node.service_builder(&sn)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .history_size(history)
            .max_publishers(MAX_PUBLISHERS)
            .open_or_create()
    })
}

fn event(node: &Node<ipc::Service>, name: &str) -> anyhow::Result<EventFactory> {
    let sn: ServiceName = name
        .try_into()
        .map_err(|e| anyhow!("service name {name:?}: {e:?}"))?;
    retry(&format!("opening event service {name:?}"), || {
        node.service_builder(&sn)
            .event()
            .max_notifiers(4)
            .open_or_create()
    })
}

/// Every service of one arm, opened (or created) with the QoS of the module docs' table.
struct Services {
    state: PubSubFactory<JointState>,
    command: PubSubFactory<TorqueCommand>,
    status: PubSubFactory<ArmStatus>,
    model: PubSubFactory<ArmModel>,
    health: PubSubFactory<ArmHealth>,
    owner: PubSubFactory<OwnerRequest>,
    wake: EventFactory,
}

impl Services {
    fn open(node: &Node<ipc::Service>, arm: &str) -> anyhow::Result<Services> {
        Ok(Services {
            state: pubsub(node, &service_name(arm, "state"), 0)?,
            command: pubsub(node, &service_name(arm, "command"), 0)?,
            status: pubsub(node, &service_name(arm, "status"), 1)?,
            model: pubsub(node, &service_name(arm, "model"), 1)?,
            health: pubsub(node, &service_name(arm, "health"), 1)?,
            owner: pubsub(node, &service_name(arm, "owner"), 0)?,
            wake: event(node, &service_name(arm, "wake"))?,
        })
    }
}

fn publisher<T: ZeroCopySend + core::fmt::Debug + 'static>(
    f: &PubSubFactory<T>,
    what: &str,
) -> anyhow::Result<Pub<T>> {
    f.publisher_builder()
        .create()
        .map_err(|e| anyhow!("{what} publisher: {e:?}"))
}

/// Buffer 1; `history`: samples requested on connect (0 or 1).
fn subscriber<T: ZeroCopySend + core::fmt::Debug + 'static>(
    f: &PubSubFactory<T>,
    what: &str,
    history: usize,
) -> anyhow::Result<Sub<T>> {
    let b = f.subscriber_builder().buffer_size(1);
    let b = if history > 0 {
        b.history_request(history)
    } else {
        b
    };
    b.create().map_err(|e| anyhow!("{what} subscriber: {e:?}"))
}

/// The bus-cycle process's ports.
pub struct BusPorts {
    /// Joint state out.
    pub state: Pub<JointState>,
    /// Torque commands in.
    pub command: Sub<TorqueCommand>,
    /// Status out.
    pub status: Pub<ArmStatus>,
    /// The active model's records out (history 1).
    pub model: Pub<ArmModel>,
    /// Per-module health out (history 1).
    pub health: Pub<ArmHealth>,
    /// "New state" wake-up out.
    pub wake: Notifier<ipc::Service>,
    /// Claim and enable requests in.
    pub owner: Sub<OwnerRequest>,
    /// The command service (its publishers' nodes verify a claim).
    pub command_service: PubSubFactory<TorqueCommand>,
    /// The owner service (its publishers' nodes identify a claimant).
    pub owner_service: PubSubFactory<OwnerRequest>,
}

impl BusPorts {
    /// Opens (or creates) every service of `arm` and the bus side's ports.
    pub fn open(node: &Node<ipc::Service>, arm: &str) -> anyhow::Result<BusPorts> {
        let s = Services::open(node, arm)?;
        Ok(BusPorts {
            state: publisher(&s.state, "state")?,
            command: subscriber(&s.command, "command", 0)?,
            status: publisher(&s.status, "status")?,
            model: publisher(&s.model, "model")?,
            health: publisher(&s.health, "health")?,
            wake: s
                .wake
                .notifier_builder()
                .create()
                .map_err(|e| anyhow!("wake notifier: {e:?}"))?,
            owner: subscriber(&s.owner, "owner", 0)?,
            command_service: s.command,
            owner_service: s.owner,
        })
    }
}

/// The controller process's ports.
pub struct ControlPorts {
    /// Joint state in.
    pub state: Sub<JointState>,
    /// Torque commands out.
    pub command: Pub<TorqueCommand>,
    /// Status in (history 1: the latest on connect).
    pub status: Sub<ArmStatus>,
    /// The active model's records in (history 1).
    pub model: Sub<ArmModel>,
    /// "New state" wake-ups in.
    pub wake: Listener<ipc::Service>,
    /// Claim and enable requests out.
    pub owner: Pub<OwnerRequest>,
    /// New motions, enables and disables in (from a bridge).
    pub trajectory: Sub<TrajectoryRequest>,
}

impl ControlPorts {
    /// Opens (or creates) every service of `arm` and the controller side's ports.
    pub fn open(node: &Node<ipc::Service>, arm: &str) -> anyhow::Result<ControlPorts> {
        let s = Services::open(node, arm)?;
        Ok(ControlPorts {
            state: subscriber(&s.state, "state", 0)?,
            command: publisher(&s.command, "command")?,
            status: subscriber(&s.status, "status", 1)?,
            model: subscriber(&s.model, "model", 1)?,
            wake: s
                .wake
                .listener_builder()
                .create()
                .map_err(|e| anyhow!("wake listener: {e:?}"))?,
            owner: publisher(&s.owner, "owner")?,
            trajectory: subscriber(
                &pubsub(node, &service_name(arm, "trajectory"), 0)?,
                "trajectory",
                0,
            )?,
        })
    }
}

/// The ports of a bridge (`modrob ros2`): an observer of state, status and model that may send
/// trajectory requests. It never publishes on the loop's own services, so however slow it is
/// it delays no cycle (every service is "latest value wins").
pub struct BridgePorts {
    /// Joint state in.
    pub state: Sub<JointState>,
    /// Commands in (the torques the controller sends).
    pub command: Sub<TorqueCommand>,
    /// Status in (history 1).
    pub status: Sub<ArmStatus>,
    /// The active model's records in (history 1).
    pub model: Sub<ArmModel>,
    /// Per-module health in (history 1).
    pub health: Sub<ArmHealth>,
    /// Trajectory, enable and disable requests out.
    pub trajectory: Pub<TrajectoryRequest>,
}

impl BridgePorts {
    /// Opens (or creates) the services of `arm` a bridge uses.
    pub fn open(node: &Node<ipc::Service>, arm: &str) -> anyhow::Result<BridgePorts> {
        let s = Services::open(node, arm)?;
        Ok(BridgePorts {
            state: subscriber(&s.state, "state", 0)?,
            command: subscriber(&s.command, "command", 0)?,
            status: subscriber(&s.status, "status", 1)?,
            model: subscriber(&s.model, "model", 1)?,
            health: subscriber(&s.health, "health", 1)?,
            trajectory: publisher(
                &pubsub(node, &service_name(arm, "trajectory"), 0)?,
                "trajectory",
            )?,
        })
    }
}

/// A viewer's ports (the Foxglove bridge of `modrob bus --foxglove`): subscribers only, each
/// with buffer 1 and the services' safe overflow, so a slow or stalled viewer never holds up a
/// publisher — the bus cycle overwrites the sample the viewer has not read yet.
pub struct ViewPorts {
    /// Joint state in.
    pub state: Sub<JointState>,
    /// The owning controller's torque commands in.
    pub command: Sub<TorqueCommand>,
    /// Status in (history 1).
    pub status: Sub<ArmStatus>,
    /// The active model's records in (history 1).
    pub model: Sub<ArmModel>,
}

impl ViewPorts {
    /// Opens (or creates) the services of `arm` a viewer reads.
    pub fn open(node: &Node<ipc::Service>, arm: &str) -> anyhow::Result<ViewPorts> {
        let s = Services::open(node, arm)?;
        Ok(ViewPorts {
            state: subscriber(&s.state, "state", 0)?,
            command: subscriber(&s.command, "command", 0)?,
            status: subscriber(&s.status, "status", 1)?,
            model: subscriber(&s.model, "model", 1)?,
        })
    }
}

/// A supervisor's view of the status service (`modrob serve`'s watchdog): its own node and a
/// status subscriber with buffer 1, history 1 and safe overflow — it never holds up the bus
/// cycle, however late it reads.
pub struct StatusObserver {
    // Field order = drop order: the port before its node.
    status: Sub<ArmStatus>,
    _node: Node<ipc::Service>,
}

impl StatusObserver {
    /// Creates node `node_name` and subscribes to `arm`'s status (opening or creating the
    /// service).
    pub fn open(node_name: &str, arm: &str) -> anyhow::Result<StatusObserver> {
        let (node, _) = create_node(node_name)?;
        let f = pubsub(&node, &service_name(arm, "status"), 1)?;
        Ok(StatusObserver {
            status: subscriber(&f, "status", 1)?,
            _node: node,
        })
    }

    /// The next status received, if any (a receive error counts as none).
    pub fn receive(&self) -> Option<ArmStatus> {
        match self.status.receive() {
            Ok(Some(s)) => Some(*s),
            _ => None,
        }
    }
}

/// Node name of the ROS 2 bridge of `arm`.
pub fn bridge_node_name(arm: &str) -> String {
    format!("modrob-ros2-{arm}")
}
