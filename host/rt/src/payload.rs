//! Zero-copy payloads shared by the bus-cycle process and the controller over iceoryx2.
//!
//! Every type is `#[repr(C)]`, fixed-size and pointer-free (iceoryx2's `ZeroCopySend`), with an
//! explicit `type_name` so a peer in another language can match it. Arrays hold
//! [`MAX_JOINTS`] entries; only the first `n` are meaningful.
//!
//! Time stamps: `*_mono_ns` are `CLOCK_MONOTONIC` nanoseconds ([`super::clock::now_ns`]), the
//! clock both processes on one machine share; `t_ns` is the arm's own sample time (the
//! simulated time for the simulated arm, the SYNC time for a CAN arm).

use iceoryx2::prelude::*;

/// Largest number of joints one arm may have on the real-time services.
pub const MAX_JOINTS: usize = 8;

/// Per-joint status bit: the last torque command was clamped at the joint's limit.
pub const JOINT_SATURATED: u16 = 1 << 0;
/// Per-joint status bit: the joint is beyond its record's position limits.
pub const JOINT_BEYOND_LIMITS: u16 = 1 << 1;
/// Per-joint status bit: the joint is braked (safe stop or not enabled).
pub const JOINT_BRAKED: u16 = 1 << 2;
/// Per-joint status bit: the drive reports a fault.
pub const JOINT_FAULT: u16 = 1 << 3;

/// State of the arm as the bus-cycle process runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ArmState {
    /// The bus is being brought up; no state published yet.
    Commissioning = 0,
    /// Up and braked, waiting for an enable.
    Ready = 1,
    /// Torque commands are applied.
    Running = 2,
    /// Commands were late, stale or absent: safe torque (zero + brake) until re-enabled.
    SafeStop = 3,
    /// The arm side failed; the bus-cycle process stops.
    Fault = 4,
}

impl ArmState {
    /// From the wire value; unknown values read as [`ArmState::Fault`].
    pub fn from_u32(v: u32) -> ArmState {
        match v {
            0 => ArmState::Commissioning,
            1 => ArmState::Ready,
            2 => ArmState::Running,
            3 => ArmState::SafeStop,
            _ => ArmState::Fault,
        }
    }

    /// Lower-case name as printed by the CLI (`"safe-stop"`, …).
    pub fn name(self) -> &'static str {
        match self {
            ArmState::Commissioning => "commissioning",
            ArmState::Ready => "ready",
            ArmState::Running => "running",
            ArmState::SafeStop => "safe-stop",
            ArmState::Fault => "fault",
        }
    }
}

/// Last notable event of the bus-cycle process ([`ArmStatus::last_event`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ArmEvent {
    /// Nothing happened yet.
    None = 0,
    /// An enable request put the arm into [`ArmState::Running`].
    Enabled = 1,
    /// Too many commands were absent (no command answered the cycle's state).
    SafeStopAbsent = 2,
    /// Too many commands were stale (answered an older state).
    SafeStopStale = 3,
    /// Too many commands were late (sent after their deadline).
    SafeStopLate = 4,
    /// The controller's iceoryx2 node was found dead (and its resources removed).
    ControllerDead = 5,
    /// The arm side reported a fault.
    ArmFault = 6,
    /// The bus-cycle process was asked to stop.
    Shutdown = 7,
    /// A controller became the arm's owner ([`super::owner`]).
    OwnerGranted = 8,
    /// The owner's node exited or was found dead: the arm has no owner (safe stop if it was
    /// running).
    OwnerReleased = 9,
    /// Torque commands from a publisher that is not the owner's were dropped (once per source).
    ForeignCommand = 10,
    /// A claim or enable request was refused (another live owner, or not verifiable).
    RequestRefused = 11,
    /// A joint was beyond its record's position or velocity limit ([`ArmStatus::limit_joint`]
    /// and the fields after it say which, the limit's value and the measured value).
    SafeStopLimit = 12,
}

impl ArmEvent {
    /// From the wire value; unknown values read as [`ArmEvent::None`].
    pub fn from_u32(v: u32) -> ArmEvent {
        match v {
            1 => ArmEvent::Enabled,
            2 => ArmEvent::SafeStopAbsent,
            3 => ArmEvent::SafeStopStale,
            4 => ArmEvent::SafeStopLate,
            5 => ArmEvent::ControllerDead,
            6 => ArmEvent::ArmFault,
            7 => ArmEvent::Shutdown,
            8 => ArmEvent::OwnerGranted,
            9 => ArmEvent::OwnerReleased,
            10 => ArmEvent::ForeignCommand,
            11 => ArmEvent::RequestRefused,
            12 => ArmEvent::SafeStopLimit,
            _ => ArmEvent::None,
        }
    }

    /// Lower-case name as printed by the CLI.
    pub fn name(self) -> &'static str {
        match self {
            ArmEvent::None => "none",
            ArmEvent::Enabled => "enabled",
            ArmEvent::SafeStopAbsent => "safe-stop",
            ArmEvent::SafeStopStale => "safe-stop",
            ArmEvent::SafeStopLate => "safe-stop",
            ArmEvent::SafeStopLimit => "safe-stop",
            ArmEvent::ControllerDead => "controller-dead",
            ArmEvent::ArmFault => "arm-fault",
            ArmEvent::Shutdown => "shutdown",
            ArmEvent::OwnerGranted => "owner",
            ArmEvent::OwnerReleased => "owner-released",
            ArmEvent::ForeignCommand => "foreign-command",
            ArmEvent::RequestRefused => "request-refused",
        }
    }

    /// Why a safe stop happened (`"absent"`, `"stale"`, `"late"`, `"limit"`), if this is one.
    pub fn reason(self) -> Option<&'static str> {
        match self {
            ArmEvent::SafeStopAbsent => Some("absent"),
            ArmEvent::SafeStopStale => Some("stale"),
            ArmEvent::SafeStopLate => Some("late"),
            ArmEvent::SafeStopLimit => Some("limit"),
            _ => None,
        }
    }
}

/// Joint state of one bus cycle, published by the bus-cycle process on `modrob/<arm>/state`.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("modrob::JointState")]
pub struct JointState {
    /// Cycle number, +1 per bus cycle, starting at 0.
    pub seq: u64,
    /// Sample time on the arm's clock, ns.
    pub t_ns: u64,
    /// When the state was published, `CLOCK_MONOTONIC` ns.
    pub stamp_mono_ns: u64,
    /// The command answering this state must be sent by then, `CLOCK_MONOTONIC` ns (the next
    /// cycle's start).
    pub reply_by_mono_ns: u64,
    /// Bus cycle period, ns (the controller's `dt`).
    pub period_ns: u64,
    /// Number of joints used in the arrays.
    pub n: u32,
    /// [`ArmState`] as `u32`.
    pub arm_state: u32,
    /// Joint positions, rad (m for prismatic joints).
    pub q: [f64; MAX_JOINTS],
    /// Joint velocities, rad/s (m/s), as the drives report them.
    pub dq: [f64; MAX_JOINTS],
    /// Per-joint status bits (`JOINT_*`).
    pub status: [u16; MAX_JOINTS],
}

impl JointState {
    /// All zero, state [`ArmState::Commissioning`].
    pub const ZERO: JointState = JointState {
        seq: 0,
        t_ns: 0,
        stamp_mono_ns: 0,
        reply_by_mono_ns: 0,
        period_ns: 0,
        n: 0,
        arm_state: ArmState::Commissioning as u32,
        q: [0.0; MAX_JOINTS],
        dq: [0.0; MAX_JOINTS],
        status: [0; MAX_JOINTS],
    };

    /// The arm state.
    pub fn state(&self) -> ArmState {
        ArmState::from_u32(self.arm_state)
    }
}

/// Command mode: apply [`TorqueCommand::tau`].
pub const MODE_TORQUE: u32 = 1;
/// Command mode: the controller holds back (not yet running); the bus keeps the arm braked.
pub const MODE_IDLE: u32 = 0;

/// Torque command, published by the controller on `modrob/<arm>/command`.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("modrob::TorqueCommand")]
pub struct TorqueCommand {
    /// Controller's own sequence number, +1 per command.
    pub seq: u64,
    /// `seq` of the [`JointState`] this command answers.
    pub answers_seq: u64,
    /// Copied from the state's `reply_by_mono_ns`: after this the command is late.
    pub deadline_mono_ns: u64,
    /// When the command was sent, `CLOCK_MONOTONIC` ns.
    pub sent_mono_ns: u64,
    /// Time the control law took for this command, ns (diagnostics).
    pub compute_ns: u64,
    /// `MODE_TORQUE` or `MODE_IDLE`.
    pub mode: u32,
    /// Number of joints used in `tau`.
    pub n: u32,
    /// Joint torques, N·m (N for prismatic joints).
    pub tau: [f64; MAX_JOINTS],
}

impl TorqueCommand {
    /// All zero, mode idle.
    pub const ZERO: TorqueCommand = TorqueCommand {
        seq: 0,
        answers_seq: 0,
        deadline_mono_ns: 0,
        sent_mono_ns: 0,
        compute_ns: 0,
        mode: MODE_IDLE,
        n: 0,
        tau: [0.0; MAX_JOINTS],
    };
}

/// Longest assembly name carried in [`ArmStatus`], bytes.
pub const MAX_NAME: usize = 32;

/// Which assembly and model the bus-cycle process runs and in which state, published on
/// `modrob/<arm>/status` (history 1: a late subscriber gets the latest).
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("modrob::ArmStatus")]
pub struct ArmStatus {
    /// +1 per published status.
    pub seq: u64,
    /// Bus cycle of the last event.
    pub event_cycle: u64,
    /// FNV-1a 64 of the postcard encoding of the assembly's records (see [`super::model_hash`]).
    pub model_hash: u64,
    /// Bus cycle period, ns.
    pub period_ns: u64,
    /// Bus cycles so far.
    pub cycles: u64,
    /// Cycles without a fresh command while running, total.
    pub missed_total: u64,
    /// Number of safe stops so far.
    pub safe_stops: u64,
    /// The last limit safe stop ([`ArmEvent::SafeStopLimit`]): the limit's value, rad, m, rad/s
    /// or m/s (signed: −velocity_limit for the negative velocity limit).
    pub limit_value: f64,
    /// The last limit safe stop: the measured value (q or q̇), same units.
    pub limit_measured: f64,
    /// The last limit safe stop: the joint, 1-based from the base; 0 = none so far.
    pub limit_joint: u32,
    /// The last limit safe stop: which limit, `protocol::emcy::JointLimit::code` (1 upper,
    /// 2 lower, 3 +velocity, 4 −velocity); 0 = none.
    pub limit_kind: u32,
    /// Degrees of freedom.
    pub dof: u32,
    /// [`ArmState`] as `u32`.
    pub state: u32,
    /// [`ArmEvent`] as `u32`.
    pub last_event: u32,
    /// Bytes used in `assembly`.
    pub assembly_len: u32,
    /// Assembly name, UTF-8, truncated to [`MAX_NAME`] bytes.
    pub assembly: [u8; MAX_NAME],
    /// Command samples dropped because their publisher is not the owner's, total.
    pub foreign_commands: u64,
    /// Claims and enable requests refused, total.
    pub refused_requests: u64,
    /// Bus cycle at which the current owner was granted the arm (0 without an owner).
    pub owner_since_cycle: u64,
    /// The owner's command publisher, iceoryx2 `UniquePublisherId::value` as `[low, high]`
    /// 64-bit halves (`[0, 0]` = no owner).
    pub owner_publisher: [u64; 2],
    /// The command publisher of the last refused claimant, same encoding (`[0, 0]` = none):
    /// how a refused controller learns the answer.
    pub refused_publisher: [u64; 2],
    /// Process id of the owner (0 = no owner), from its iceoryx2 node id.
    pub owner_pid: u32,
    /// Controller kind code of the owner ([`controller_name`]; 0 = no owner).
    pub owner_controller: u32,
}

impl ArmStatus {
    /// A status for an assembly name (truncated at a char boundary to [`MAX_NAME`] bytes).
    pub fn new(assembly: &str, dof: u32, model_hash: u64, period_ns: u64) -> ArmStatus {
        let mut name = [0u8; MAX_NAME];
        let mut len = assembly.len().min(MAX_NAME);
        while !assembly.is_char_boundary(len) {
            len -= 1;
        }
        name[..len].copy_from_slice(&assembly.as_bytes()[..len]);
        ArmStatus {
            seq: 0,
            event_cycle: 0,
            model_hash,
            period_ns,
            cycles: 0,
            missed_total: 0,
            safe_stops: 0,
            limit_value: 0.0,
            limit_measured: 0.0,
            limit_joint: 0,
            limit_kind: 0,
            dof,
            state: ArmState::Commissioning as u32,
            last_event: ArmEvent::None as u32,
            assembly_len: len as u32,
            assembly: name,
            foreign_commands: 0,
            refused_requests: 0,
            owner_since_cycle: 0,
            owner_publisher: [0; 2],
            refused_publisher: [0; 2],
            owner_pid: 0,
            owner_controller: 0,
        }
    }

    /// The owner's command publisher id (`None` = no owner).
    pub fn owner_publisher(&self) -> Option<u128> {
        let id = join_id(self.owner_publisher);
        (id != 0).then_some(id)
    }

    /// The last refused claimant's command publisher id.
    pub fn refused_publisher(&self) -> Option<u128> {
        let id = join_id(self.refused_publisher);
        (id != 0).then_some(id)
    }

    /// The assembly name (empty if the bytes are not UTF-8).
    pub fn assembly(&self) -> &str {
        let len = (self.assembly_len as usize).min(MAX_NAME);
        core::str::from_utf8(&self.assembly[..len]).unwrap_or("")
    }

    /// The arm state.
    pub fn state(&self) -> ArmState {
        ArmState::from_u32(self.state)
    }

    /// The last event.
    pub fn event(&self) -> ArmEvent {
        ArmEvent::from_u32(self.last_event)
    }

    /// The last limit safe stop: (joint 1-based, limit, limit value, measured value).
    pub fn limit(&self) -> Option<(u32, protocol::emcy::JointLimit, f64, f64)> {
        let l = protocol::emcy::JointLimit::from_code(u8::try_from(self.limit_kind).ok()?)?;
        (self.limit_joint > 0).then_some((
            self.limit_joint,
            l,
            self.limit_value,
            self.limit_measured,
        ))
    }
}

/// [`ModuleHealth::nmt_state`] when no heartbeat was heard (none yet, or lost).
pub const NMT_UNKNOWN: u8 = 0xFF;

/// One module's health as the bus-cycle process's CANopen master hears it (links included).
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("modrob::ModuleHealth")]
pub struct ModuleHealth {
    /// Serial number (identity 0x1018:4).
    pub serial: u32,
    /// EMCY messages from the module so far (error resets, code 0, included).
    pub emcy_count: u32,
    /// Boot-up messages seen (reset or re-plugged).
    pub boot_ups: u32,
    /// Node-ID.
    pub node: u8,
    /// NMT state code of its last heartbeat (0x00, 0x04, 0x05, 0x7F), [`NMT_UNKNOWN`] if none.
    pub nmt_state: u8,
    /// 1: its heartbeat stopped for longer than the consumer time.
    pub heartbeat_lost: u8,
    /// Error register of the last EMCY.
    pub emcy_register: u8,
    /// Error code of the last EMCY (0 with `emcy_count == 0`).
    pub emcy_code: u16,
    /// Explicit padding (zero).
    pub reserved: u16,
    /// Time since its last heartbeat when the sample was taken, µs (bus clock); `u64::MAX`:
    /// never heard.
    pub heartbeat_age_us: u64,
    /// When the last EMCY arrived, `CLOCK_MONOTONIC` ns (0: none).
    pub emcy_mono_ns: u64,
}

impl ModuleHealth {
    /// Nothing known.
    pub const ZERO: ModuleHealth = ModuleHealth {
        serial: 0,
        emcy_count: 0,
        boot_ups: 0,
        node: 0,
        nmt_state: NMT_UNKNOWN,
        heartbeat_lost: 0,
        emcy_register: 0,
        emcy_code: 0,
        reserved: 0,
        heartbeat_age_us: u64::MAX,
        emcy_mono_ns: 0,
    };

    /// The NMT state name of [`Self::nmt_state`] (`"operational"`, …, `"unknown"`).
    pub fn nmt_name(&self) -> &'static str {
        match self.nmt_state {
            0x00 => "boot-up",
            0x04 => "stopped",
            0x05 => "operational",
            0x7F => "pre-operational",
            _ => "unknown",
        }
    }
}

/// Every module's health, published by the bus-cycle process on `modrob/<arm>/health` with
/// each status (history 1) and right before an arm fault's status. An arm side without CAN
/// modules (the plant alone) publishes `n = 0`.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("modrob::ArmHealth")]
pub struct ArmHealth {
    /// Bus cycle the sample was taken at.
    pub cycle: u64,
    /// When it was taken, `CLOCK_MONOTONIC` ns.
    pub stamp_mono_ns: u64,
    /// Modules used in `modules`, in the order the master watches them (chain order).
    pub n: u32,
    /// Explicit padding (zero).
    pub reserved: u32,
    /// Per module.
    pub modules: [ModuleHealth; MAX_MODULES],
}

impl ArmHealth {
    /// No modules.
    pub const ZERO: ArmHealth = ArmHealth {
        cycle: 0,
        stamp_mono_ns: 0,
        n: 0,
        reserved: 0,
        modules: [ModuleHealth::ZERO; MAX_MODULES],
    };

    /// The modules used.
    pub fn modules(&self) -> &[ModuleHealth] {
        &self.modules[..(self.n as usize).min(MAX_MODULES)]
    }
}

/// Event id on `modrob/<arm>/wake`: a new [`JointState`] was published.
pub const EVENT_STATE: usize = 1;

/// A 128-bit iceoryx2 id as `[low, high]` 64-bit halves (the wire form in payloads: a peer
/// in another language has no portable 128-bit integer).
pub fn split_id(id: u128) -> [u64; 2] {
    [id as u64, (id >> 64) as u64]
}

/// Inverse of [`split_id`].
pub fn join_id(halves: [u64; 2]) -> u128 {
    u128::from(halves[0]) | (u128::from(halves[1]) << 64)
}

/// Controller kind names by code (`OwnerRequest::controller`, `ArmStatus::owner_controller`).
pub const CONTROLLER_NAMES: [&str; 5] = ["none", "id", "pb", "pbafc", "pid"];

/// The controller kind name of a code (`"unknown"` out of range).
pub fn controller_name(code: u32) -> &'static str {
    CONTROLLER_NAMES
        .get(code as usize)
        .copied()
        .unwrap_or("unknown")
}

/// [`OwnerRequest::kind`]: claim ownership of the arm.
pub const REQUEST_CLAIM: u32 = 1;
/// [`OwnerRequest::kind`]: (re-)enable the arm; accepted from the owner only.
pub const REQUEST_ENABLE: u32 = 2;

/// A controller's request to the bus-cycle process, published on `modrob/<arm>/owner`
/// (see [`super::owner`] for the protocol). The bus identifies the sender by the sample's
/// publisher and that publisher's node (iceoryx2's bookkeeping), not by these fields: `pid`
/// is informational, `command_publisher` must belong to the sender's node.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("modrob::OwnerRequest")]
pub struct OwnerRequest {
    /// +1 per request of this controller.
    pub seq: u64,
    /// The sender's command publisher, `UniquePublisherId::value` as [`split_id`] halves.
    pub command_publisher: [u64; 2],
    /// [`REQUEST_CLAIM`] or [`REQUEST_ENABLE`].
    pub kind: u32,
    /// Controller kind code ([`controller_name`]).
    pub controller: u32,
    /// The sender's own process id (informational).
    pub pid: u32,
    /// Zero.
    pub reserved: u32,
}

/// Largest number of modules (joints and links) one [`ArmModel`] carries.
pub const MAX_MODULES: usize = 16;

/// The records the active model was synthesized from, published by the bus-cycle process on
/// `modrob/<arm>/model` (history 1: a controller that connects later gets it), so a controller
/// can build the same model without a characterization file — the commissioned arm's own
/// records, exactly as uploaded (`protocol::record` encoding: version, postcard, CRC-32).
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("modrob::ArmModel")]
pub struct ArmModel {
    /// [`super::model_hash`] of the records (equals [`ArmStatus::model_hash`]).
    pub model_hash: u64,
    /// Number of records, base first.
    pub count: u32,
    /// Bytes used in each entry of `records`.
    pub lens: [u16; MAX_MODULES],
    /// Encoded records.
    pub records: [[u8; protocol::record::MAX_ENCODED_LEN]; MAX_MODULES],
}

/// Why an [`ArmModel`] could not be built or read.
#[derive(Debug, thiserror::Error)]
pub enum ArmModelError {
    /// More modules than [`MAX_MODULES`].
    #[error("{0} modules, the model service carries at most {MAX_MODULES}")]
    TooMany(usize),
    /// A record could not be encoded.
    #[error("record {index} (serial {serial}): encoding failed: {detail}")]
    Encode {
        /// Chain position, base = 0.
        index: usize,
        /// Serial from the record.
        serial: u32,
        /// The encoder's message.
        detail: String,
    },
    /// A `count` or `lens` entry out of range.
    #[error("model service: {0}")]
    Malformed(String),
    /// A record did not decode or validate.
    #[error("model service record {index}: {detail}")]
    Record {
        /// Chain position, base = 0.
        index: usize,
        /// Decoder / validator message (names the byte offset or field).
        detail: String,
    },
}

impl ArmModel {
    /// Encodes `records` (base first).
    pub fn new(
        records: &[protocol::record::ModuleRecord],
        model_hash: u64,
    ) -> Result<Box<ArmModel>, ArmModelError> {
        if records.len() > MAX_MODULES {
            return Err(ArmModelError::TooMany(records.len()));
        }
        let mut m = Box::new(ArmModel {
            model_hash,
            count: records.len() as u32,
            lens: [0; MAX_MODULES],
            records: [[0; protocol::record::MAX_ENCODED_LEN]; MAX_MODULES],
        });
        for (i, r) in records.iter().enumerate() {
            let len = protocol::record::encode(r, &mut m.records[i]).map_err(|e| {
                ArmModelError::Encode {
                    index: i,
                    serial: r.identity.serial,
                    detail: format!("{e}"),
                }
            })?;
            m.lens[i] = len as u16;
        }
        Ok(m)
    }

    /// Decodes and validates every record (CRC, version, postcard, physical consistency).
    pub fn records(&self) -> Result<Vec<protocol::record::ModuleRecord>, ArmModelError> {
        let n = self.count as usize;
        if n == 0 || n > MAX_MODULES {
            return Err(ArmModelError::Malformed(format!(
                "count {n} (must be 1..={MAX_MODULES})"
            )));
        }
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            let len = usize::from(self.lens[i]);
            if len > protocol::record::MAX_ENCODED_LEN {
                return Err(ArmModelError::Malformed(format!(
                    "record {i}: length {len} > {}",
                    protocol::record::MAX_ENCODED_LEN
                )));
            }
            let r = protocol::record::decode(&self.records[i][..len]).map_err(|e| {
                ArmModelError::Record {
                    index: i,
                    detail: format!("{e}"),
                }
            })?;
            protocol::record::validate(&r).map_err(|e| ArmModelError::Record {
                index: i,
                detail: format!("serial {}: {e}", r.identity.serial),
            })?;
            out.push(r);
        }
        Ok(out)
    }
}

/// Most waypoints one [`TrajectoryRequest`] carries.
pub const MAX_TRAJECTORY_POINTS: usize = 256;

/// [`TrajectoryRequest::kind`]: follow the table of waypoints from now on.
pub const TRAJECTORY_TABLE: u32 = 1;
/// [`TrajectoryRequest::kind`]: (re-)enable the arm (the owner's controller asks the bus).
pub const TRAJECTORY_ENABLE: u32 = 2;
/// [`TrajectoryRequest::kind`]: disable: the controller stops commanding torque (idle), so the
/// bus brakes the arm through its safe stop, and waits for an enable.
pub const TRAJECTORY_DISABLE: u32 = 3;

/// A new motion (or an enable/disable) for the running controller, published on
/// `modrob/<arm>/trajectory` by a bridge (`modrob ros2`) and polled without blocking by the
/// controller, which acts on it only while it owns the arm. The sender has checked the table
/// against the records' limits for the model `model_hash`; the controller checks the hash and
/// the start position again before it takes the table.
#[derive(Clone, Copy, Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("modrob::TrajectoryRequest")]
pub struct TrajectoryRequest {
    /// +1 per request of the sender.
    pub seq: u64,
    /// [`super::model_hash`] of the model the table was checked on.
    pub model_hash: u64,
    /// `TRAJECTORY_*`.
    pub kind: u32,
    /// Joints per waypoint.
    pub n: u32,
    /// Waypoints used.
    pub points: u32,
    /// The sender's process id (informational).
    pub pid: u32,
    /// Waypoint times from the start, s (the first is 0).
    pub t_s: [f64; MAX_TRAJECTORY_POINTS],
    /// Waypoint positions, rad (m), joints `0..n`.
    pub q: [[f64; MAX_JOINTS]; MAX_TRAJECTORY_POINTS],
}

impl TrajectoryRequest {
    /// All zero.
    pub const ZERO: TrajectoryRequest = TrajectoryRequest {
        seq: 0,
        model_hash: 0,
        kind: 0,
        n: 0,
        points: 0,
        pid: 0,
        t_s: [0.0; MAX_TRAJECTORY_POINTS],
        q: [[0.0; MAX_JOINTS]; MAX_TRAJECTORY_POINTS],
    };

    /// The waypoints as rows `t_s, q_1, …, q_n` (what [`modrob_model::control::SplineTable::new`]
    /// takes), or why the counts are out of range.
    pub fn rows(&self) -> Result<Vec<Vec<f64>>, String> {
        let (n, p) = (self.n as usize, self.points as usize);
        if n == 0 || n > MAX_JOINTS {
            return Err(format!(
                "trajectory request {}: {n} joints (1..={MAX_JOINTS})",
                self.seq
            ));
        }
        if p > MAX_TRAJECTORY_POINTS {
            return Err(format!(
                "trajectory request {}: {p} points (at most {MAX_TRAJECTORY_POINTS})",
                self.seq
            ));
        }
        Ok((0..p)
            .map(|i| {
                let mut r = Vec::with_capacity(n + 1);
                r.push(self.t_s[i]);
                r.extend_from_slice(&self.q[i][..n]);
                r
            })
            .collect())
    }
}
