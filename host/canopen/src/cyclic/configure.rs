//! [`configure`]: from a commissioned assembly to enabled CST drives (sequence in the parent
//! module's docs).

use protocol::cia402::DriveState;
use protocol::cob::NodeId;
use protocol::pdo::{TorqueGroup, torque_rpdo_mapping};
use protocol::profile::{self, status};
use protocol::time::Instant;
use protocol::wire::CanFrame;

use super::sdo::{Sdo, zero_feed};
use super::{
    CycleStats, CyclicError, CyclicMaster, CyclicOptions, Group, Joint, TpdoLayout, choose_layout,
    cycle_budget,
};
use crate::bus::CanBus;
use crate::commission::Commissioned;
use crate::commission::link::Link;

/// Joint modules of a commissioned assembly: (node, serial, joint data).
fn joint_list(c: &Commissioned) -> Vec<(NodeId, u32, protocol::record::JointData)> {
    c.modules
        .iter()
        .zip(&c.records)
        .filter_map(|(m, r)| {
            let j = r.joint()?;
            Some((NodeId::new(m.node_id)?, m.serial, j.joint))
        })
        .collect()
}

fn refusal_reason(status: u32) -> Option<&'static str> {
    match status & status::RECORD_MASK {
        status::RECORD_VALID => {}
        status::RECORD_MISSING => return Some("no record stored"),
        status::RECORD_UNREADABLE => return Some("record storage unreadable"),
        status::RECORD_UNDECODABLE => {
            return Some("stored record does not decode (version, CRC, layout)");
        }
        status::RECORD_INVALID => return Some("record fails validation"),
        _ => return Some("unknown record status"),
    }
    (status & status::TORQUE_REFUSED != 0).then_some("module refuses torque")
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
    let (auto, auto_budget) = choose_layout(
        list.len(),
        opts.rate_hz,
        opts.bitrate,
        hb_s,
        opts.max_bus_load,
    );
    let (layout, budget) = match (opts.tpdo, auto) {
        (Some(l), _) => (
            l,
            cycle_budget(list.len(), l, opts.rate_hz, opts.bitrate, hb_s),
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

    let mut joints = Vec::with_capacity(list.len());
    let mut node_joint = [0u8; 128];
    for (j, (node, serial, data)) in list.iter().enumerate() {
        let rated = f64::from(data.rated_torque);
        let max_permille = profile::max_command_permille(f64::from(data.torque_limit), rated);
        node_joint[usize::from(node.get())] = (j + 1) as u8;
        joints.push(Joint {
            node: *node,
            serial: *serial,
            joint_type: data.joint_type,
            counts_per_rev: 1,
            rated_nm: rated,
            max_permille,
            misses: 0,
        });
    }
    let mut groups = Vec::new();
    for first in (0..joints.len()).step_by(TorqueGroup::JOINTS_PER_FRAME) {
        let len = (joints.len() - first).min(TorqueGroup::JOINTS_PER_FRAME);
        groups.push(Group {
            cob_id: 0x200 + u16::from(joints[first].node.get()),
            first,
            len,
        });
    }

    let host = NodeId::new(opts.host_node).ok_or(CyclicError::Options {
        field: "host_node",
        value: f64::from(opts.host_node),
        requirement: "must be a node-ID 1..=127",
    })?;
    let heartbeat = CanFrame::new_standard(0x700 + u16::from(host.get()), &[0x05]);
    let sync = CanFrame::new_standard(protocol::cob::SYNC, &[]);
    let (Some(heartbeat), Some(sync)) = (heartbeat, sync) else {
        return Err(CyclicError::Options {
            field: "host_node",
            value: f64::from(opts.host_node),
            requirement: "heartbeat COB-ID must be a standard identifier",
        });
    };

    let mut s = Sdo {
        link: Link::with_bitrate(bus, opts.bitrate),
        cfg: opts.sdo,
        heartbeat: None,
        feed: None,
    };
    s.link.set_stop(opts.stop);
    s.link.bound(
        "drive configuration".into(),
        opts.configure_per_joint * joints.len() as u32,
    );
    // 1. Refusals first: nothing is written to any module before every joint passed.
    for jt in &joints {
        let st = s.read_u32(jt.node, jt.serial, profile::STATUS, 0, 4)?;
        if let Some(reason) = refusal_reason(st) {
            return Err(CyclicError::RecordRefused {
                node: jt.node.get(),
                serial: jt.serial,
                status: st,
                reason,
            });
        }
        let serial = s.read_u32(jt.node, jt.serial, profile::IDENTITY, 4, 4)?;
        if serial != jt.serial {
            return Err(CyclicError::SerialMismatch {
                node: jt.node.get(),
                expected: jt.serial,
                found: serial,
            });
        }
    }
    // 2. Pre-operational, PDOs, mode.
    for jt in &joints {
        s.link.nmt(0x80, Some(jt.node))?;
    }
    for (j, jt) in joints.iter_mut().enumerate() {
        let (n, sn) = (jt.node, jt.serial);
        let cpr = s.read_u32(n, sn, profile::COUNTS_PER_REV, 0, 4)?;
        jt.counts_per_rev = cpr.max(1);
        let g = &groups[j / TorqueGroup::JOINTS_PER_FRAME];
        let slot = (j - g.first) as u8;
        s.write(
            n,
            sn,
            profile::RPDO1_COMM,
            1,
            &u32::from(g.cob_id).to_le_bytes(),
        )?;
        s.write(n, sn, profile::RPDO1_COMM, 2, &[1])?;
        s.write(n, sn, profile::RPDO1_MAP, 0, &[0])?;
        let map = torque_rpdo_mapping(slot);
        for (k, e) in map.entries().iter().enumerate() {
            s.write(
                n,
                sn,
                profile::RPDO1_MAP,
                k as u8 + 1,
                &e.to_u32().to_le_bytes(),
            )?;
        }
        s.write(n, sn, profile::RPDO1_MAP, 0, &[map.entries().len() as u8])?;
        s.write(n, sn, profile::TPDO1_COMM, 2, &[1])?;
        s.write(n, sn, profile::TPDO1_MAP, 0, &[0])?;
        s.write(
            n,
            sn,
            profile::TPDO1_MAP,
            1,
            &profile::MAP_POSITION.to_le_bytes(),
        )?;
        let count = match layout {
            TpdoLayout::PositionVelocity => {
                s.write(
                    n,
                    sn,
                    profile::TPDO1_MAP,
                    2,
                    &profile::MAP_VELOCITY.to_le_bytes(),
                )?;
                2u8
            }
            TpdoLayout::PositionOnly => 1u8,
        };
        s.write(n, sn, profile::TPDO1_MAP, 0, &[count])?;
        s.write(n, sn, profile::MODES_OF_OPERATION, 0, &[10])?;
    }
    // 3. Host heartbeat consumer, heartbeat on, NMT start.
    let consumer =
        u32::from(host.get()) << 16 | (opts.consumer_timeout.as_millis() as u32 & 0xFFFF);
    for jt in &joints {
        s.write(
            jt.node,
            jt.serial,
            profile::CONSUMER_HEARTBEAT,
            1,
            &consumer.to_le_bytes(),
        )?;
    }
    s.heartbeat = Some((heartbeat, opts.host_heartbeat_period, s.link.now()));
    s.keep_alive()?;
    for jt in &joints {
        s.link.nmt(0x01, Some(jt.node))?;
    }
    // 4. CiA 402 enable, the watchdog of the joints enabled so far fed with zero torque.
    s.feed = Some((zero_feed(&groups, sync), period, s.link.now()));
    if let Err(e) = enable_all(&mut s, &joints) {
        // Disable what was enabled, even after a stop request or past the bound (each write
        // is bounded by the SDO client's timeouts).
        s.link.set_stop(None);
        s.link.clear_bound();
        for jt in &joints {
            let _ = s.write(
                jt.node,
                jt.serial,
                profile::CONTROLWORD,
                0,
                &0u16.to_le_bytes(),
            );
            let _ = s.link.nmt(0x80, Some(jt.node));
        }
        return Err(e);
    }
    s.link.clear_bound();
    let next_heartbeat = s.heartbeat.as_ref().map_or(s.link.now(), |h| h.2);
    // SYNC on whole multiples of the period of the bus clock (deterministic phase).
    let now = s.link.now();
    let per = period.as_micros().max(1) as u64;
    let first_sync = Instant::from_micros(now.as_micros().div_ceil(per) * per);
    let n = joints.len();
    Ok(CyclicMaster {
        joints,
        groups,
        node_joint,
        layout,
        budget,
        period,
        next_sync: first_sync,
        heartbeat_period: opts.host_heartbeat_period,
        next_heartbeat,
        heartbeat,
        sync,
        received: vec![false; n],
        stats: CycleStats::default(),
        opts: opts.clone(),
        hb_watch: None,
    })
}

pub(super) fn enable_all<B: CanBus + ?Sized>(
    s: &mut Sdo<'_, B>,
    joints: &[Joint],
) -> Result<(), CyclicError> {
    for jt in joints {
        for cw in [0x06u16, 0x07, 0x0F] {
            s.write(
                jt.node,
                jt.serial,
                profile::CONTROLWORD,
                0,
                &cw.to_le_bytes(),
            )?;
        }
        let sw = s.read_u32(jt.node, jt.serial, profile::STATUSWORD, 0, 2)? as u16;
        if DriveState::from_statusword(sw) != Some(DriveState::OperationEnabled) {
            return Err(CyclicError::NotEnabled {
                node: jt.node.get(),
                serial: jt.serial,
                statusword: sw,
            });
        }
    }
    Ok(())
}
