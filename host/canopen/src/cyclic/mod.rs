//! # The cyclic CANopen torque master: control over SYNC/PDO with the firmware in the loop
//!
//! [`configure`] turns a [`Commissioned`] assembly into a running cyclic synchronous torque
//! (CST) loop; [`CyclicMaster::cycle`] runs one control period; [`CyclicMaster::quick_stop`] /
//! [`CyclicMaster::enable`] switch the drives off and on without leaving the cycle;
//! [`CyclicMaster::stop`] brings the arm to rest. `modrob_lab::experiment::tracking` closes the
//! loop over the simulated bus with a controller of [`modrob_model::control`] in virtual time;
//! `modrob_rt::canopen_arm::CanopenArm` is the master as the arm side of the iceoryx2 bus-cycle
//! process (`modrob_rt::arm_side::ArmSide`). Modules: [`budget`] (frames and bits per cycle), `error`.
//!
//! ## The machine and its pump
//! Every state of the cyclic exchange — configuration, CiA 402 enable, the running cycle, quick
//! stop, re-enable, stop — is a state of one sans-IO machine,
//! [`protocol::master::cyclic::Cyclic`] (frames and time in, frames, deadlines and typed events
//! out; no clock, no allocation after construction). [`CyclicMaster`] is its pump over any
//! [`crate::bus::CanBus`]: it sends what the machine hands out, waits in `recv` until the
//! machine's next deadline, feeds back what arrived, and turns the machine's events into
//! [`CyclicError`]s. Virtual time (the simulated bus advances while `recv` waits) and real time
//! differ only in the bus's `recv` and `now`. While an SDO transfer runs, the machine's timers
//! keep firing: the host heartbeat and, once the nodes are started, zero torques + SYNC every
//! period (an enabled drive faults without commands) — nothing is interleaved by hand.
//!
//! ## Configuration (per joint node, pre-operational, SDO)
//! 1. **refusal check first** — 0x2004 module status: a module whose record is missing,
//!    unreadable, undecodable or invalid, or that refuses torque, stops `configure` before any
//!    object is written ([`CyclicError::RecordRefused`], naming node and serial); 0x1018:4 must
//!    still be the commissioned serial ([`CyclicError::SerialMismatch`]). Joint by joint.
//! 2. NMT *enter pre-operational* (the joint nodes), then per joint: 0x2006
//!    encoder counts/rev; RPDO1 (0x1400:1 COB-ID, 0x1400:2 = 1, 0x1600 mapping); TPDO1
//!    (0x1800:2 = 1, 0x1A00 mapping); 0x6060 = 10 (CST); 0x1016:1 = `host << 16 | consumer ms`.
//!    The host heartbeat runs from the start of `configure`
//!    ([`CyclicOptions::host_heartbeat_period`]).
//! 3. NMT *start* the joint nodes.
//! 4. CiA 402 enable, joint by joint in chain order (the bus now carries every started node's
//!    TPDOs each period): controlword 0x06 (shutdown) → 0x07 (switch on) → 0x0F (enable
//!    operation), statusword 0x6041 read back must be *Operation enabled* (`sw & 0x6F == 0x27`);
//!    otherwise every joint gets controlword 0 (disable voltage), NMT pre-operational, and
//!    [`CyclicError::NotEnabled`] names the node. Zero-torque RPDOs + SYNC go out every period
//!    from NMT start on, so the joints enabled first do not trip their command deadline (the
//!    firmware counts the enable as the last command).
//!
//! The whole configuration is bounded by `configure_per_joint` × joints (bus clock; past it
//! [`CyclicError::Bus`] with the bound names the first unfinished joint); the stop flag
//! ([`CyclicOptions::stop`]) is checked every 20 ms of waiting. A failure in steps 1–2 leaves
//! the PDO objects of the nodes configured so far changed but no drive enabled and every node
//! pre-operational or as it was; no [`CyclicMaster`] exists.
//!
//! ## Torque RPDO: joints packed densely
//! Joint j (0-based, in chain order, link modules skipped) is at group `j / 4`, slot `j % 4`
//! of the multi-joint torque frame of `protocol::pdo` ([`protocol::pdo::TorqueGroup`]); the group's COB-ID is
//! the default RPDO1 COB-ID of its first joint node (`0x200 + node`), written to 0x1400:1 of
//! every member, and each member maps `slot` dummies + 0x6071 ([`protocol::pdo::torque_rpdo_mapping`]). An
//! assembly with link modules between joints (assembly I: 9 modules, 6 joints) thus needs
//! ⌈N_joints/4⌉ frames (2), not ⌈N_modules/4⌉ (3).
//!
//! Torque conversion (N·m → ‰ of the record's rated torque, the unit of 0x6071):
//! `p = round(1000 τ / τ_rated)` (half away from zero), clamped to
//! `±min(32767, ⌊1000 τ_limit / τ_rated⌋)` ([`protocol::profile::permille_from_nm`],
//! [`protocol::profile::max_command_permille`]) so the firmware never sees more than the record's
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
//! `t_k = t_0 + k T` (`t_0` the first whole multiple of the period after configuration). The
//! call (1) sends the torque group RPDOs at once (the modules hold them until SYNC; sending them
//! before the wait keeps them ahead of SYNC, which would win the arbitration if both were
//! queued together), (2) receives until `t_k` (late TPDOs are counted), (3) sends the host
//! heartbeat when due and SYNC, (4) collects every joint's TPDO until all arrived or `t_k + T`,
//! and returns; an EMCY of a joint (error code ≠ 0) or a heartbeat fault seen during the call
//! is returned as its error once the period is complete. The TPDO
//! answers SYNC k with the position at SYNC k; the caller computes the torque from it and
//! passes it to the next call, which sends it right away; it is applied from SYNC k+1 on:
//! **one period of actuation latency**, as in the direct mode's `actuation_delay_cycles = 1`.
//! A call that comes so late that the torque frames cannot be on the wire before `t_k` moves
//! SYNC later by their bus time and counts an overrun.
//! [`CyclicMaster::cycle_now`] is the same exchange paced by the caller (the real-time
//! bus-cycle process, which sleeps to its own absolute deadlines): the period starts at the
//! call, SYNC follows the torque frames' bus time, the TPDOs are collected for a given window.
//! Position: `q = 2π · counts / counts_per_rev` rad (prismatic: `counts / cpr` m) — the raw
//! joint coordinate; δ^J is part of the model's γ (synthesis.md), so `q` goes to the model
//! unchanged. Velocity (if mapped): counts/s the same way. A missing TPDO keeps the joint's
//! previous value and marks it stale; more than [`CyclicOptions::max_consecutive_misses`] in
//! a row is [`CyclicError::MissedTpdos`].
//!
//! ## Heartbeat watch ([`CyclicMaster::watch_heartbeats`])
//! Every module's heartbeat (producer time set at commissioning; link modules too — they send
//! no TPDO) is watched by the machine's heartbeat consumers (`protocol::heartbeat`), the timer
//! of each starting at the call, also while quick stop / enable run (a fault seen then is
//! returned by the next cycle): a boot-up is [`CyclicError::NodeReset`], a joint whose
//! heartbeat is not *operational* is [`CyclicError::NodeState`], a module silent for longer
//! than the timeout is [`CyclicError::HeartbeatLost`] — the arm changed or broke; the caller
//! stops it and re-commissions. A module plugged in after commissioning boots without
//! node-ID and stays silent (no boot-up, no heartbeat); with
//! [`CyclicOptions::lss_probe_period`] the watch also sends an LSS *identify non-configured
//! remote slave* (cs 0x4C) once per probe period, right after a cycle's TPDOs are in (the bus
//! is quiet until the next period's torque frames), and an answer (cs 0x50) is
//! [`CyclicError::UnconfiguredModule`] — the same change, the same re-commissioning. Nothing is allocated per cycle: buffers are sized in
//! [`configure`] ([`CyclicMaster::sample_buffer`]).

pub mod budget;
mod configure;
mod error;
mod health;
mod master;

use protocol::cob::NodeId;
use protocol::master::cyclic::Cyclic;
use protocol::sdo::client::ClientConfig;
use protocol::time::{Duration, Instant};

pub use budget::{CycleBudget, TpdoLayout, choose_layout, cycle_budget};
pub use configure::configure;
pub use error::CyclicError;
pub use health::ModuleHealth;
pub use master::STOP_BOUND;

#[cfg(doc)]
use crate::commission::Commissioned;

/// The sans-IO machine the master pumps: up to 127 joints (and 127 watched modules), one
/// CANopen bus.
pub type Machine = Cyclic<127>;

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
    /// Total time bound of the drive configuration ([`configure`]) per joint, bus clock;
    /// exceeding it is an error naming the joint's node being configured.
    pub configure_per_joint: Duration,
    /// Period of the LSS probe for modules plugged in while the arm runs
    /// ([`protocol::lss::UnconfiguredProbe`], started by [`CyclicMaster::watch_heartbeats`];
    /// counted in the bus budget); `None`: no probe. An answer is
    /// [`CyclicError::UnconfiguredModule`].
    pub lss_probe_period: Option<Duration>,
    /// Stop request (SIGINT/SIGTERM): [`configure`]'s waits end once it is set; drives already
    /// enabled are disabled again (controlword 0, NMT pre-operational).
    pub stop: Option<crate::commission::StopFlag>,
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
            configure_per_joint: Duration::from_millis(200),
            lss_probe_period: None,
            stop: None,
        }
    }

    /// For a real bus: as [`Self::virtual_time`] with an SDO timeout of 100 ms and a drive
    /// configuration bound of 2 s per joint.
    pub fn real_bus(rate_hz: f64) -> Self {
        CyclicOptions {
            sdo: ClientConfig {
                timeout: Duration::from_millis(100),
                ..Self::virtual_time(rate_hz).sdo
            },
            configure_per_joint: Duration::from_secs(2),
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
        if hb.is_zero()
            || self.consumer_timeout < 2 * hb
            || self.consumer_timeout.as_millis() > 0xFFFF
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

/// The configured cyclic master: a thin pump of [`protocol::master::cyclic::Cyclic`] over any
/// [`crate::bus::CanBus`]. Built by [`configure`].
#[derive(Debug)]
pub struct CyclicMaster {
    machine: Box<Machine>,
    layout: TpdoLayout,
    budget: CycleBudget,
    period: Duration,
    stats: CycleStats,
    opts: CyclicOptions,
    /// A watch fault (heartbeat lost, reset) seen while a drive-state change ran: reported by
    /// the next cycle.
    pending: Option<CyclicError>,
    /// Health of the watched modules ([`CyclicMaster::health`]), sized by
    /// [`CyclicMaster::watch_heartbeats`].
    health: Vec<ModuleHealth>,
}
