//! [`configure`]: from a commissioned assembly to enabled CST drives (sequence in the parent
//! module's docs), by pumping [`protocol::master::cyclic::Cyclic::configure`].

use protocol::cob::NodeId;
use protocol::master::cyclic::{Action, BuildError, Config, JointSpec};

use super::master::{STOP_BOUND, Until};
use super::{
    CycleStats, CyclicError, CyclicMaster, CyclicOptions, Machine, choose_layout, cycle_budget,
};
use crate::bus::CanBus;
use crate::commission::Commissioned;

/// Joint modules of a commissioned assembly, in chain order.
fn joint_list(c: &Commissioned) -> Vec<JointSpec> {
    c.modules
        .iter()
        .zip(&c.records)
        .filter_map(|(m, r)| {
            let j = r.joint()?;
            Some(JointSpec {
                node: NodeId::new(m.node_id)?,
                serial: m.serial,
                joint_type: j.joint.joint_type,
                rated_torque: f64::from(j.joint.rated_torque),
                torque_limit: f64::from(j.joint.torque_limit),
            })
        })
        .collect()
}

/// Configures every joint of `c` for cyclic synchronous torque over `bus` and enables the
/// drives (see the module docs for the sequence). On error nothing is left enabled.
pub fn configure<B: CanBus + ?Sized>(
    bus: &mut B,
    c: &Commissioned,
    opts: &CyclicOptions,
) -> Result<CyclicMaster, CyclicError> {
    let period = opts.check()?;
    let list = joint_list(c);
    if list.is_empty() {
        return Err(CyclicError::NoJoints);
    }
    let hb_s = opts.host_heartbeat_period.as_secs_f64();
    let probe_s = opts.lss_probe_period.map_or(0.0, |p| p.as_secs_f64());
    let (auto, auto_budget) = choose_layout(
        list.len(),
        opts.rate_hz,
        opts.bitrate,
        hb_s,
        probe_s,
        opts.max_bus_load,
    );
    let (layout, budget) = match (opts.tpdo, auto) {
        (Some(l), _) => (
            l,
            cycle_budget(list.len(), l, opts.rate_hz, opts.bitrate, hb_s, probe_s),
        ),
        (None, Some(l)) => (l, auto_budget),
        (None, None) => {
            return Err(CyclicError::BusBudget {
                rate_hz: opts.rate_hz,
                frames: auto_budget.frames,
                bits: auto_budget.bits,
                bitrate: opts.bitrate,
                load: auto_budget.load,
                limit: opts.max_bus_load,
            });
        }
    };
    let host = NodeId::new(opts.host_node).ok_or(CyclicError::Options {
        field: "host_node",
        value: f64::from(opts.host_node),
        requirement: "must be a node-ID 1..=127",
    })?;
    let per_joint_total = opts.configure_per_joint * list.len() as u32;
    let cfg = Config {
        period,
        bitrate: opts.bitrate,
        layout,
        host,
        host_heartbeat: opts.host_heartbeat_period,
        // `check` bounds the consumer time to 65 535 ms.
        consumer_ms: u16::try_from(opts.consumer_timeout.as_millis()).unwrap_or(u16::MAX),
        max_consecutive_misses: opts.max_consecutive_misses,
        sdo: opts.sdo,
        configure_bound: per_joint_total,
        enable_bound: per_joint_total,
        stop_bound: STOP_BOUND,
    };
    let machine = Machine::new(&list, cfg).map_err(|e| match e {
        BuildError::NoJoints => CyclicError::NoJoints,
        BuildError::TooManyJoints { .. } | BuildError::DuplicateNode(_) => CyclicError::Options {
            field: "joints",
            value: list.len() as f64,
            requirement: "at most 127 joints with distinct node-IDs",
        },
    })?;
    let mut m = CyclicMaster {
        machine: Box::new(machine),
        layout,
        budget,
        period,
        stats: CycleStats::default(),
        opts: opts.clone(),
        pending: None,
        health: Vec::new(),
    };
    m.machine.configure(bus.now());
    m.pump(bus, Until::Done(Action::Configure), opts.stop)?;
    Ok(m)
}
