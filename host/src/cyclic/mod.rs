//! # The cyclic CANopen torque master: control over SYNC/PDO with the firmware in the loop
//!
//! [`configure`] turns a [`Commissioned`] assembly into a running cyclic synchronous torque
//! (CST) loop; [`CyclicMaster::cycle`] runs one control period; [`CyclicMaster::stop`] brings
//! the arm to rest. [`tracking::run_tracking`] closes the loop over the simulated bus with a
//! controller of [`crate::control`] in virtual time.
//!
//! ## Configuration (per joint node, pre-operational, SDO)
//! 1. **refusal check first** — 0x2004 module status: a module whose record is missing,
//!    unreadable, undecodable or invalid, or that refuses torque, stops `configure` before any
//!    object is written ([`CyclicError::RecordRefused`], naming node and serial); 0x1018:4 must
//!    still be the commissioned serial ([`CyclicError::SerialMismatch`]).
//! 2. NMT *enter pre-operational* (the joint nodes), then per joint: 0x2006 encoder counts/rev;
//!    RPDO1 (0x1400:1 COB-ID, 0x1400:2 = 1, 0x1600 mapping); TPDO1 (0x1800:2 = 1, 0x1A00
//!    mapping); 0x6060 = 10 (CST).
//! 3. 0x1016:1 = `host << 16 | consumer ms` on every joint, the host heartbeat starts
//!    ([`CyclicOptions::host_heartbeat_period`]; it is also sent between all later SDO transfers),
//!    NMT *start* the joint nodes.
//! 4. CiA 402 enable: controlword 0x06 (shutdown) → 0x07 (switch on) → 0x0F (enable operation),
//!    statusword 0x6041 read back must be *Operation enabled* (`sw & 0x6F == 0x27`) for every
//!    joint; otherwise every joint gets controlword 0 (disable voltage), NMT pre-operational,
//!    and [`CyclicError::NotEnabled`] names the node.
//!
//! ## Torque RPDO: joints packed densely
//! Joint j (0-based, in chain order, link modules skipped) is at group `j / 4`, slot `j % 4`
//! of the multi-joint torque frame of `protocol::pdo` ([`TorqueGroup`]); the group's COB-ID is
//! the default RPDO1 COB-ID of its first joint node (`0x200 + node`), written to 0x1400:1 of
//! every member, and each member maps `slot` dummies + 0x6071 ([`torque_rpdo_mapping`]). An
//! assembly with link modules between joints (assembly I: 9 modules, 6 joints) thus needs
//! ⌈N_joints/4⌉ frames (2), not ⌈N_modules/4⌉ (3).
//!
//! Torque conversion (N·m → ‰ of the record's rated torque, the unit of 0x6071):
//! `p = round(1000 τ / τ_rated)` (half away from zero), clamped to
//! `±min(32767, ⌊1000 τ_limit / τ_rated⌋)` so the firmware never sees more than the record's
//! torque limit. Quantization: ≤ ½ ‰ of τ_rated, i.e. `τ_rated / 2000` N·m.
//!
//! ## TPDO: position + velocity, or position only
//! [`budget::choose_layout`] computes the per-cycle bus load from the frames' worst-case bit
//! lengths; position + velocity (8 bytes) is used if the load stays within
//! [`CyclicOptions::max_bus_load`] (default 90 %, leaving room for heartbeats, EMCY and SDO),
//! else position only (4 bytes, velocity from the host's Kalman filter), else `configure`
//! refuses ([`CyclicError::BusBudget`]). Assembly I at 1 Mbit/s: 54.8 % full at 500 Hz →
//! full; 109.5 % full / 85.5 % compact at 1 kHz → compact.
//!
//! ## One period ([`CyclicMaster::cycle`])
//! `t_k = t_0 + k T`. The call (1) sends the torque group RPDOs at once (the modules hold them
//! until SYNC; sending them before the wait keeps them ahead of SYNC, which would win the
//! arbitration if both were queued together), (2) receives until `t_k` (late TPDOs are
//! counted, an EMCY of a joint is an error), (3) sends the host heartbeat when due and SYNC,
//! (4) collects every joint's TPDO until all arrived or `t_k + T`, and returns. The TPDO
//! answers SYNC k with the position at SYNC k; the caller computes the torque from it and
//! passes it to the next call, which sends it right away; it is applied from SYNC k+1 on:
//! **one period of actuation latency**, as in the direct mode's `actuation_delay_cycles = 1`.
//! A call that comes so late that the torque frames cannot be on the wire before `t_k` moves
//! SYNC back by their bus time and counts an overrun.
//! Position: `q = 2π · counts / counts_per_rev` rad (prismatic: `counts / cpr` m) — the raw
//! joint coordinate; δ^J is part of the model's γ (synthesis.md), so `q` goes to the model
//! unchanged. Velocity (if mapped): counts/s the same way. A missing TPDO keeps the joint's
//! previous value and marks it stale; more than [`CyclicOptions::max_consecutive_misses`] in
//! a row is [`CyclicError::MissedTpdos`]. Nothing is allocated per cycle: buffers are sized in
//! [`configure`] ([`CyclicMaster::sample_buffer`]).

pub mod budget;
mod error;
pub mod tracking;

use protocol::cia402::DriveState;
use protocol::cob::NodeId;
use protocol::emcy::Emcy;
use protocol::pdo::{TorqueGroup, torque_rpdo_mapping};
use protocol::record::JointType;
use protocol::sdo::client::{ClientConfig, Mode};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::bit_time::frame_bits;

pub use budget::{CycleBudget, TpdoLayout, choose_layout, cycle_budget};
pub use error::CyclicError;

use crate::bus::CanBus;
use crate::commission::link::Link;
use crate::commission::{Commissioned, sdo};

/// Object indices the master writes or reads.
pub mod objects {
    /// Consumer heartbeat time, sub 1.
    pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
    /// Identity, sub 4 = serial.
    pub const IDENTITY: u16 = 0x1018;
    /// RPDO1 communication (sub 1 COB-ID, sub 2 transmission type).
    pub const RPDO1_COMM: u16 = 0x1400;
    /// RPDO1 mapping.
    pub const RPDO1_MAP: u16 = 0x1600;
    /// TPDO1 communication.
    pub const TPDO1_COMM: u16 = 0x1800;
    /// TPDO1 mapping.
    pub const TPDO1_MAP: u16 = 0x1A00;
    /// Module status (modrob firmware).
    pub const MODULE_STATUS: u16 = 0x2004;
    /// Encoder counts per revolution, joint side.
    pub const COUNTS_PER_REV: u16 = 0x2006;
    /// Controlword.
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword.
    pub const STATUSWORD: u16 = 0x6041;
    /// Modes of operation.
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Position actual value mapping entry (i32).
    pub const MAP_POSITION: u32 = 0x6064_0020;
    /// Velocity actual value mapping entry (i32).
    pub const MAP_VELOCITY: u32 = 0x606C_0020;
}

/// Bits of 0x2004 the master checks (mirrors `firmware::od::status`).
mod status {
    pub const RECORD_MASK: u32 = 0xF;
    pub const TORQUE_REFUSED: u32 = 1 << 4;
}

/// Options of [`configure`].
#[derive(Clone, Debug, PartialEq)]
pub struct CyclicOptions {
    /// Control (SYNC) rate, Hz.
    pub rate_hz: f64,
    /// Bus bit rate, bit/s (for the budget).
    pub bitrate: u32,
    /// Largest bus load the cyclic frames may take (0..1].
    pub max_bus_load: f64,
    /// Force a TPDO layout; `None` = chosen by the budget (module docs).
    pub tpdo: Option<TpdoLayout>,
    /// The host's node-ID for its heartbeat (0x700 + id).
    pub host_node: u8,
    /// Period of the host heartbeat.
    pub host_heartbeat_period: Duration,
    /// Heartbeat consumer time written to every joint's 0x1016:1 (the module faults when the
    /// host heartbeat is missing this long); ≥ 2 × the heartbeat period.
    pub consumer_timeout: Duration,
    /// A joint may miss this many TPDOs in a row; one more is an error.
    pub max_consecutive_misses: u32,
    /// SDO client settings for configuration and stop.
    pub sdo: ClientConfig,
}

impl CyclicOptions {
    /// For the in-process simulated bus (virtual time): 1 Mbit/s, 90 % load, host node 0x7F,
    /// heartbeat 10 ms, consumer 50 ms, 3 misses, SDO timeout 5 ms.
    pub fn virtual_time(rate_hz: f64) -> Self {
        CyclicOptions {
            rate_hz,
            bitrate: 1_000_000,
            max_bus_load: 0.9,
            tpdo: None,
            host_node: 0x7F,
            host_heartbeat_period: Duration::from_millis(10),
            consumer_timeout: Duration::from_millis(50),
            max_consecutive_misses: 3,
            sdo: ClientConfig {
                timeout: Duration::from_millis(5),
                retries: 2,
                blksize: 127,
                crc: true,
            },
        }
    }

    /// For a real bus: as [`Self::virtual_time`] with an SDO timeout of 100 ms.
    pub fn real_bus(rate_hz: f64) -> Self {
        CyclicOptions {
            sdo: ClientConfig {
                timeout: Duration::from_millis(100),
                ..Self::virtual_time(rate_hz).sdo
            },
            ..Self::virtual_time(rate_hz)
        }
    }

    fn check(&self) -> Result<Duration, CyclicError> {
        let bad = |field, value, requirement| {
            Err(CyclicError::Options {
                field,
                value,
                requirement,
            })
        };
        if !(self.rate_hz.is_finite() && self.rate_hz >= 1.0 && self.rate_hz <= 10_000.0) {
            return bad("rate_hz", self.rate_hz, "must be in [1, 10000] Hz");
        }
        if !(self.max_bus_load > 0.0 && self.max_bus_load <= 1.0) {
            return bad("max_bus_load", self.max_bus_load, "must be in (0, 1]");
        }
        if NodeId::new(self.host_node).is_none() {
            return bad(
                "host_node",
                f64::from(self.host_node),
                "must be a node-ID 1..=127",
            );
        }
        let hb = self.host_heartbeat_period;
        if hb.is_zero() || self.consumer_timeout < 2 * hb || self.consumer_timeout.as_millis() > 0xFFFF
        {
            return bad(
                "consumer_timeout",
                self.consumer_timeout.as_secs_f64(),
                "must be at least twice the host heartbeat period (> 0) and at most 65535 ms",
            );
        }
        let period_us = (1e6 / self.rate_hz).round() as u64;
        Ok(Duration::from_micros(period_us))
    }
}

/// One control period's measurement, sized by [`CyclicMaster::sample_buffer`].
#[derive(Clone, Debug, PartialEq)]
pub struct JointSample {
    /// Time of the SYNC the positions answer (bus clock).
    pub time: Instant,
    /// Joint positions, rad (m for prismatic): the raw joint coordinate.
    pub q: Vec<f64>,
    /// Joint velocities from 0x606C, rad/s; meaningful only if [`Self::has_velocity`].
    pub dq: Vec<f64>,
    /// Whether the TPDO maps velocity.
    pub has_velocity: bool,
    /// Raw 0x6064 counts.
    pub counts: Vec<i32>,
    /// `true`: no TPDO from this joint in this period (value kept from the last one).
    pub stale: Vec<bool>,
}

/// Counters of the cyclic exchange.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CycleStats {
    /// Periods run.
    pub cycles: u64,
    /// Frames the host sent in cycles (heartbeat, torque RPDOs, SYNC).
    pub frames_sent: u64,
    /// Frames the host received in cycles.
    pub frames_received: u64,
    /// Bits of those frames (exact stuffing of the actual bits).
    pub bits: u64,
    /// Bits of the last cycle.
    pub last_cycle_bits: u32,
    /// Frames of the last cycle (sent + received).
    pub last_cycle_frames: u32,
    /// TPDOs missing at their deadline.
    pub missed_tpdos: u64,
    /// TPDOs that arrived after their deadline.
    pub late_tpdos: u64,
    /// Largest time from SYNC sent to the last TPDO received, µs (bus clock).
    pub max_collect_us: u64,
    /// Periods whose start had already passed when `cycle` was called.
    pub overruns: u64,
}

#[derive(Clone, Debug)]
struct Joint {
    node: NodeId,
    serial: u32,
    joint_type: JointType,
    counts_per_rev: u32,
    rated_nm: f64,
    max_permille: i16,
    misses: u32,
}

#[derive(Clone, Copy, Debug)]
struct Group {
    cob_id: u16,
    first: usize,
    len: usize,
}

/// The configured cyclic master. Built by [`configure`].
#[derive(Debug)]
pub struct CyclicMaster {
    joints: Vec<Joint>,
    groups: Vec<Group>,
    /// Node-ID → joint index + 1 (0 = not a joint).
    node_joint: [u8; 128],
    layout: TpdoLayout,
    budget: CycleBudget,
    period: Duration,
    next_sync: Instant,
    heartbeat_period: Duration,
    next_heartbeat: Instant,
    heartbeat: CanFrame,
    sync: CanFrame,
    received: Vec<bool>,
    stats: CycleStats,
    opts: CyclicOptions,
}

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

/// SDO helper that keeps the host heartbeat alive between transfers.
struct Sdo<'a, B: CanBus + ?Sized> {
    link: Link<'a, B>,
    cfg: ClientConfig,
    heartbeat: Option<(CanFrame, Duration, Instant)>,
}

impl<B: CanBus + ?Sized> Sdo<'_, B> {
    fn keep_alive(&mut self) -> Result<(), CyclicError> {
        if let Some((f, period, next)) = &mut self.heartbeat {
            let now = self.link.now();
            if now >= *next {
                self.link.send(f)?;
                *next = now + *period;
            }
        }
        Ok(())
    }

    fn write(
        &mut self,
        node: NodeId,
        serial: u32,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<(), CyclicError> {
        self.keep_alive()?;
        sdo::download(&mut self.link, node, self.cfg, index, sub, data).map_err(|source| {
            CyclicError::Sdo {
                node: node.get(),
                serial,
                action: "write",
                index,
                sub,
                source,
            }
        })?;
        Ok(())
    }

    fn read_u32(
        &mut self,
        node: NodeId,
        serial: u32,
        index: u16,
        sub: u8,
        size: usize,
    ) -> Result<u32, CyclicError> {
        self.keep_alive()?;
        let mut buf = [0u8; 8];
        let (len, _) = sdo::upload(
            &mut self.link,
            node,
            self.cfg,
            index,
            sub,
            Mode::Segmented,
            &mut buf,
        )
        .map_err(|source| CyclicError::Sdo {
            node: node.get(),
            serial,
            action: "read",
            index,
            sub,
            source,
        })?;
        if len != size {
            return Err(CyclicError::Length {
                node: node.get(),
                serial,
                index,
                sub,
                expected: size,
                got: len,
            });
        }
        let mut b = [0u8; 4];
        b[..size.min(4)].copy_from_slice(&buf[..size.min(4)]);
        Ok(u32::from_le_bytes(b))
    }
}

fn refusal_reason(status: u32) -> Option<&'static str> {
    match status & status::RECORD_MASK {
        0 => {}
        1 => return Some("no record stored"),
        2 => return Some("record storage unreadable"),
        3 => return Some("stored record does not decode (version, CRC, layout)"),
        4 => return Some("record fails validation"),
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
    let (auto, auto_budget) =
        choose_layout(list.len(), opts.rate_hz, opts.bitrate, hb_s, opts.max_bus_load);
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
        let limit = f64::from(data.torque_limit);
        let max_permille = if rated > 0.0 {
            (1000.0 * limit / rated).floor().clamp(0.0, 32767.0) as i16
        } else {
            0
        };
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
    };
    // 1. Refusals first: nothing is written to any module before every joint passed.
    for jt in &joints {
        let st = s.read_u32(jt.node, jt.serial, objects::MODULE_STATUS, 0, 4)?;
        if let Some(reason) = refusal_reason(st) {
            return Err(CyclicError::RecordRefused {
                node: jt.node.get(),
                serial: jt.serial,
                status: st,
                reason,
            });
        }
        let serial = s.read_u32(jt.node, jt.serial, objects::IDENTITY, 4, 4)?;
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
        let cpr = s.read_u32(n, sn, objects::COUNTS_PER_REV, 0, 4)?;
        jt.counts_per_rev = cpr.max(1);
        let g = &groups[j / TorqueGroup::JOINTS_PER_FRAME];
        let slot = (j - g.first) as u8;
        s.write(n, sn, objects::RPDO1_COMM, 1, &u32::from(g.cob_id).to_le_bytes())?;
        s.write(n, sn, objects::RPDO1_COMM, 2, &[1])?;
        s.write(n, sn, objects::RPDO1_MAP, 0, &[0])?;
        let map = torque_rpdo_mapping(slot);
        for (k, e) in map.entries().iter().enumerate() {
            s.write(n, sn, objects::RPDO1_MAP, k as u8 + 1, &e.to_u32().to_le_bytes())?;
        }
        s.write(n, sn, objects::RPDO1_MAP, 0, &[map.entries().len() as u8])?;
        s.write(n, sn, objects::TPDO1_COMM, 2, &[1])?;
        s.write(n, sn, objects::TPDO1_MAP, 0, &[0])?;
        s.write(n, sn, objects::TPDO1_MAP, 1, &objects::MAP_POSITION.to_le_bytes())?;
        let count = match layout {
            TpdoLayout::PositionVelocity => {
                s.write(n, sn, objects::TPDO1_MAP, 2, &objects::MAP_VELOCITY.to_le_bytes())?;
                2u8
            }
            TpdoLayout::PositionOnly => 1u8,
        };
        s.write(n, sn, objects::TPDO1_MAP, 0, &[count])?;
        s.write(n, sn, objects::MODES_OF_OPERATION, 0, &[10])?;
    }
    // 3. Host heartbeat consumer, heartbeat on, NMT start.
    let consumer = u32::from(host.get()) << 16 | (opts.consumer_timeout.as_millis() as u32 & 0xFFFF);
    for jt in &joints {
        s.write(jt.node, jt.serial, objects::CONSUMER_HEARTBEAT, 1, &consumer.to_le_bytes())?;
    }
    s.heartbeat = Some((heartbeat, opts.host_heartbeat_period, s.link.now()));
    s.keep_alive()?;
    for jt in &joints {
        s.link.nmt(0x01, Some(jt.node))?;
    }
    // 4. CiA 402 enable.
    if let Err(e) = enable_all(&mut s, &joints) {
        for jt in &joints {
            let _ = s.write(jt.node, jt.serial, objects::CONTROLWORD, 0, &0u16.to_le_bytes());
            let _ = s.link.nmt(0x80, Some(jt.node));
        }
        return Err(e);
    }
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
    })
}

fn enable_all<B: CanBus + ?Sized>(s: &mut Sdo<'_, B>, joints: &[Joint]) -> Result<(), CyclicError> {
    for jt in joints {
        for cw in [0x06u16, 0x07, 0x0F] {
            s.write(jt.node, jt.serial, objects::CONTROLWORD, 0, &cw.to_le_bytes())?;
        }
        let sw = s.read_u32(jt.node, jt.serial, objects::STATUSWORD, 0, 2)? as u16;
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

impl CyclicMaster {
    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Control period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The TPDO layout in use.
    pub fn layout(&self) -> TpdoLayout {
        self.layout
    }

    /// The computed per-cycle budget of the chosen layout.
    pub fn budget(&self) -> CycleBudget {
        self.budget
    }

    /// Counters so far.
    pub fn stats(&self) -> CycleStats {
        self.stats
    }

    /// Node-IDs of the joints, in joint order.
    pub fn joint_nodes(&self) -> impl Iterator<Item = u8> + '_ {
        self.joints.iter().map(|j| j.node.get())
    }

    /// Encoder resolution of joint `j`: one count, rad (m for prismatic).
    pub fn resolution(&self, j: usize) -> f64 {
        let jt = &self.joints[j];
        match jt.joint_type {
            JointType::Revolute => core::f64::consts::TAU / f64::from(jt.counts_per_rev),
            JointType::Prismatic => 1.0 / f64::from(jt.counts_per_rev),
        }
    }

    /// Torque frames per cycle.
    pub fn torque_frames(&self) -> usize {
        self.groups.len()
    }

    /// A sample buffer of the right size for [`Self::cycle`].
    pub fn sample_buffer(&self) -> JointSample {
        let n = self.joints.len();
        JointSample {
            time: self.next_sync,
            q: vec![0.0; n],
            dq: vec![0.0; n],
            has_velocity: self.layout == TpdoLayout::PositionVelocity,
            counts: vec![0; n],
            stale: vec![true; n],
        }
    }

    /// The ‰ value sent for `tau` N·m on joint `j` (module docs: rounding and clamping).
    pub fn permille(&self, j: usize, tau: f64) -> i16 {
        let jt = &self.joints[j];
        if jt.rated_nm <= 0.0 {
            return 0;
        }
        let m = f64::from(jt.max_permille);
        (1000.0 * tau / jt.rated_nm).round().clamp(-m, m) as i16
    }

    /// Rated torque of joint `j`, N·m (the unit of the ‰ commands is 1/1000 of it).
    pub fn rated_torque(&self, j: usize) -> f64 {
        self.joints[j].rated_nm
    }

    fn count(&mut self, f: &CanFrame) {
        self.stats.bits += u64::from(frame_bits(f, false));
    }

    fn send<B: CanBus + ?Sized>(&mut self, bus: &mut B, f: &CanFrame) -> Result<(), CyclicError> {
        bus.send(f)?;
        self.stats.frames_sent += 1;
        self.count(f);
        Ok(())
    }

    /// A frame outside the collection window: late TPDOs are counted, an EMCY (error code ≠ 0)
    /// of a joint is an error, everything else is ignored.
    fn other_frame(&mut self, f: &CanFrame) -> Result<(), CyclicError> {
        if let Some((node, e)) = Emcy::parse(f) {
            let j = self.node_joint[usize::from(node.get())];
            if j != 0 && e.error_code != 0 {
                return Err(CyclicError::Emcy {
                    node: node.get(),
                    serial: self.joints[usize::from(j - 1)].serial,
                    code: e.error_code,
                    register: e.error_register,
                });
            }
        }
        Ok(())
    }

    /// One control period (module docs): sends `tau` (N·m, one per joint) and SYNC, writes the
    /// sampled state into `out`. Validates `tau` before sending anything. Allocates nothing.
    pub fn cycle<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        tau: &[f64],
        out: &mut JointSample,
    ) -> Result<(), CyclicError> {
        let n = self.joints.len();
        if tau.len() != n {
            return Err(CyclicError::TorqueLength {
                expected: n,
                got: tau.len(),
            });
        }
        if out.q.len() != n || out.dq.len() != n || out.stale.len() != n || out.counts.len() != n
        {
            return Err(CyclicError::SampleSize {
                expected: n,
                got: out.q.len(),
            });
        }
        if let Some((j, &value)) = tau.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(CyclicError::NonFiniteTorque {
                joint: j,
                node: self.joints[j].node.get(),
                value,
            });
        }
        let bits0 = self.stats.bits;
        let frames0 = self.stats.frames_sent + self.stats.frames_received;
        // (1) Torques now: the modules hold them until the next SYNC. Sent before waiting so they
        // are on the wire before SYNC (SYNC 0x080 would win arbitration against 0x2xx if both
        // were queued together, and the torques would wait one more period).
        let call = bus.now();
        let mut rpdo_bits = 0u32;
        for g in 0..self.groups.len() {
            let Group { cob_id, first, len } = self.groups[g];
            let mut p = [0i16; TorqueGroup::JOINTS_PER_FRAME];
            for (s, slot) in p.iter_mut().enumerate().take(len) {
                *slot = self.permille(first + s, tau[first + s]);
            }
            if let Some(f) = TorqueGroup::encode(cob_id, &p[..len]) {
                rpdo_bits += frame_bits(&f, true);
                self.send(bus, &f)?;
            }
        }
        // Earliest SYNC: after the torque frames had the bus (worst-case bits at the bit rate).
        let rpdo_us = (u64::from(rpdo_bits) * 1_000_000).div_ceil(u64::from(self.opts.bitrate.max(1)));
        let earliest = call + Duration::from_micros(rpdo_us);
        if earliest > self.next_sync {
            self.stats.overruns += 1;
            self.next_sync = earliest;
        }
        // (2) Until the period starts.
        while let Some(f) = bus.recv(self.next_sync)? {
            self.stats.frames_received += 1;
            self.count(&f);
            if let Some(id) = f.cob_id()
                && (0x181..=0x1FF).contains(&id)
                && self.node_joint[usize::from(id - 0x180)] != 0
            {
                self.stats.late_tpdos += 1;
            } else {
                self.other_frame(&f)?;
            }
        }
        let t_sync = bus.now().max(self.next_sync);
        // (3) Heartbeat when due, SYNC.
        if t_sync >= self.next_heartbeat {
            let hb = self.heartbeat;
            self.send(bus, &hb)?;
            self.next_heartbeat = if t_sync >= self.next_heartbeat + self.heartbeat_period {
                t_sync + self.heartbeat_period
            } else {
                self.next_heartbeat + self.heartbeat_period
            };
        }
        let sync = self.sync;
        self.send(bus, &sync)?;
        // (4) Collect.
        self.received.iter_mut().for_each(|r| *r = false);
        let deadline = t_sync + self.period;
        let mut left = n;
        let want = self.layout.bytes();
        while left > 0 {
            let Some(f) = bus.recv(deadline)? else { break };
            self.stats.frames_received += 1;
            self.count(&f);
            let Some(id) = f.cob_id() else { continue };
            let j = if (0x181..=0x1FF).contains(&id) {
                self.node_joint[usize::from(id - 0x180)]
            } else {
                0
            };
            if j == 0 {
                self.other_frame(&f)?;
                continue;
            }
            let j = usize::from(j - 1);
            let p = f.payload();
            if p.len() < want || self.received[j] {
                continue;
            }
            let jt = &self.joints[j];
            let counts = i32::from_le_bytes([p[0], p[1], p[2], p[3]]);
            let scale = match jt.joint_type {
                JointType::Revolute => core::f64::consts::TAU / f64::from(jt.counts_per_rev),
                JointType::Prismatic => 1.0 / f64::from(jt.counts_per_rev),
            };
            out.counts[j] = counts;
            out.q[j] = f64::from(counts) * scale;
            if want == 8 {
                let v = i32::from_le_bytes([p[4], p[5], p[6], p[7]]);
                out.dq[j] = f64::from(v) * scale;
            }
            out.stale[j] = false;
            self.received[j] = true;
            left -= 1;
            let dt = (bus.now() - t_sync).as_micros() as u64;
            self.stats.max_collect_us = self.stats.max_collect_us.max(dt);
        }
        out.time = t_sync;
        out.has_velocity = want == 8;
        self.next_sync = t_sync + self.period;
        self.stats.cycles += 1;
        self.stats.last_cycle_bits = (self.stats.bits - bits0) as u32;
        self.stats.last_cycle_frames =
            (self.stats.frames_sent + self.stats.frames_received - frames0) as u32;
        for j in 0..n {
            if self.received[j] {
                self.joints[j].misses = 0;
                continue;
            }
            out.stale[j] = true;
            self.stats.missed_tpdos += 1;
            self.joints[j].misses += 1;
            if self.joints[j].misses > self.opts.max_consecutive_misses {
                return Err(CyclicError::MissedTpdos {
                    node: self.joints[j].node.get(),
                    serial: self.joints[j].serial,
                    misses: self.joints[j].misses,
                });
            }
        }
        Ok(())
    }

    /// Brings the arm to rest: zero torque (RPDOs + SYNC), CiA 402 quick stop (controlword
    /// 0x02) then disable voltage (0x00), the host heartbeat consumer off (0x1016:1 = 0), NMT
    /// pre-operational. Tries every joint even when one fails; returns the first error.
    pub fn stop<B: CanBus + ?Sized>(&mut self, bus: &mut B) -> Result<(), CyclicError> {
        let zeros = [0i16; TorqueGroup::JOINTS_PER_FRAME];
        for g in 0..self.groups.len() {
            let Group { cob_id, len, .. } = self.groups[g];
            if let Some(f) = TorqueGroup::encode(cob_id, &zeros[..len]) {
                self.send(bus, &f)?;
            }
        }
        let sync = self.sync;
        self.send(bus, &sync)?;
        let mut s = Sdo {
            link: Link::with_bitrate(bus, self.opts.bitrate),
            cfg: self.opts.sdo,
            heartbeat: Some((self.heartbeat, self.heartbeat_period, self.next_heartbeat)),
        };
        let mut first: Option<CyclicError> = None;
        for jt in &self.joints {
            let r = (|| {
                s.write(jt.node, jt.serial, objects::CONTROLWORD, 0, &0x02u16.to_le_bytes())?;
                s.write(jt.node, jt.serial, objects::CONTROLWORD, 0, &0x00u16.to_le_bytes())?;
                s.write(jt.node, jt.serial, objects::CONSUMER_HEARTBEAT, 1, &0u32.to_le_bytes())
            })();
            if let Err(e) = r
                && first.is_none()
            {
                first = Some(e);
            }
        }
        for jt in &self.joints {
            s.link.nmt(0x80, Some(jt.node))?;
        }
        first.map_or(Ok(()), Err)
    }
}
