//! [`CyclicError`]: why configuring or running the cyclic torque master failed. Every variant
//! that concerns one module names its node-ID and serial, and the object where one is involved.

use protocol::master::cyclic::{CommandError, Error};
use protocol::sdo::client::ClientError;

use crate::bus::BusError;

/// A failure of [`super::configure`], [`super::CyclicMaster::cycle`] or
/// [`super::CyclicMaster::stop`].
#[derive(Debug, thiserror::Error)]
pub enum CyclicError {
    /// The bus backend failed.
    #[error("bus: {0}")]
    Bus(#[from] BusError),
    /// A module sent its boot-up while the arm was running: it was reset or power-cycled
    /// (its drive, PDO configuration and node state are gone).
    #[error("node {node} (serial {serial}): boot-up while running — the module was reset")]
    NodeReset {
        /// Node-ID.
        node: u8,
        /// Serial.
        serial: u32,
    },
    /// A joint's heartbeat reports an NMT state other than operational.
    #[error(
        "node {node} (serial {serial}): heartbeat reports NMT state 0x{state:02X}, not operational (0x05)"
    )]
    NodeState {
        /// Node-ID.
        node: u8,
        /// Serial.
        serial: u32,
        /// The NMT state byte.
        state: u8,
    },
    /// No heartbeat from a module for longer than the watch's timeout (unplugged, dead, or
    /// the bus is cut between host and module).
    #[error(
        "node {node} (serial {serial}): no heartbeat for {silent_ms} ms (timeout {timeout_ms} ms)"
    )]
    HeartbeatLost {
        /// Node-ID.
        node: u8,
        /// Serial.
        serial: u32,
        /// Time since the last heartbeat, ms.
        silent_ms: u64,
        /// The timeout, ms.
        timeout_ms: u64,
    },
    /// A module without node-ID answered the running arm's LSS probe
    /// ([`super::CyclicOptions::lss_probe_period`]): it was plugged in (or reset without a
    /// stored node-ID) after commissioning and is silent until commissioned.
    #[error(
        "a module without node-ID answered the LSS probe (identify non-configured, cs 0x50 on 0x7E4): plugged in after commissioning {modules} modules"
    )]
    UnconfiguredModule {
        /// Modules commissioned (watched) when it answered.
        modules: usize,
    },
    /// An option is out of range.
    #[error("cyclic options: `{field}` = {value}: {requirement}")]
    Options {
        /// The option.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must satisfy.
        requirement: &'static str,
    },
    /// The commissioned assembly has no joint module.
    #[error("the commissioned assembly has no joint module: nothing to control")]
    NoJoints,
    /// Even the compact position-only TPDO does not fit the bus at this rate.
    #[error(
        "bus budget: {frames} frames = {bits} bits per cycle at {rate_hz} Hz is {:.1} % of {bitrate} bit/s (limit {:.0} %)",
        load * 100.0,
        limit * 100.0
    )]
    BusBudget {
        /// Control rate, Hz.
        rate_hz: f64,
        /// Frames per cycle.
        frames: u32,
        /// Bits per cycle (worst-case stuffing).
        bits: u32,
        /// Bit rate.
        bitrate: u32,
        /// Load of the cheapest mapping.
        load: f64,
        /// Allowed load.
        limit: f64,
    },
    /// An SDO transfer with a module failed.
    #[error(
        "node {node} (serial {serial}): {action} 0x{index:04X}:{sub}: {}",
        sdo_detail(error)
    )]
    Sdo {
        /// Node-ID.
        node: u8,
        /// Serial.
        serial: u32,
        /// What was being done (`"write"`, `"read"`).
        action: &'static str,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The failure.
        error: ClientError,
    },
    /// A read-back value has the wrong size.
    #[error(
        "node {node} (serial {serial}): 0x{index:04X}:{sub}: expected {expected} bytes, got {got}"
    )]
    Length {
        /// Node-ID.
        node: u8,
        /// Serial.
        serial: u32,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Expected bytes.
        expected: usize,
        /// Received bytes.
        got: usize,
    },
    /// The module's own record status (0x2004) says it will not enable torque.
    #[error(
        "node {node} (serial {serial}): module refuses torque: 0x2004 module status = {status:#010x} ({reason}); no joint was enabled"
    )]
    RecordRefused {
        /// Node-ID.
        node: u8,
        /// Serial (the commissioned one).
        serial: u32,
        /// 0x2004 value.
        status: u32,
        /// Decoded reason.
        reason: &'static str,
    },
    /// The module at this node-ID is not the commissioned one (swapped since commissioning).
    #[error(
        "node {node}: serial 0x1018:4 = {found}, commissioned serial {expected}: re-commission"
    )]
    SerialMismatch {
        /// Node-ID.
        node: u8,
        /// Commissioned serial.
        expected: u32,
        /// Serial the module reports now.
        found: u32,
    },
    /// The CiA 402 enable sequence did not reach *Operation enabled*.
    #[error(
        "node {node} (serial {serial}): statusword 0x6041 = {statusword:#06x} after enable, not Operation enabled; every joint was disabled again"
    )]
    NotEnabled {
        /// Node-ID.
        node: u8,
        /// Serial.
        serial: u32,
        /// Statusword read back.
        statusword: u16,
    },
    /// `tau` passed to `cycle` has the wrong length.
    #[error("torque command: {got} values for {expected} joints")]
    TorqueLength {
        /// Joints.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A torque value is NaN or infinite; nothing was sent.
    #[error("torque command for joint {joint} (node {node}): {value} is not finite; nothing sent")]
    NonFiniteTorque {
        /// Joint index.
        joint: usize,
        /// Node-ID.
        node: u8,
        /// The value.
        value: f64,
    },
    /// `out` was not built by [`super::CyclicMaster::sample_buffer`] for this master.
    #[error("joint sample sized for {got} joints, the master has {expected}")]
    SampleSize {
        /// Joints.
        expected: usize,
        /// Sample size.
        got: usize,
    },
    /// A joint's TPDO was missing too many cycles in a row.
    #[error("node {node} (serial {serial}): no TPDO for {misses} consecutive cycles")]
    MissedTpdos {
        /// Node-ID.
        node: u8,
        /// Serial.
        serial: u32,
        /// Consecutive misses.
        misses: u32,
    },
    /// A joint sent an emergency message (fault) during the cycle.
    #[error(
        "node {node} (serial {serial}): EMCY {code:#06x} (error register {register:#04x}){}",
        emcy_detail(*code, *register, vendor)
    )]
    Emcy {
        /// Node-ID.
        node: u8,
        /// Serial.
        serial: u32,
        /// Emergency error code.
        code: u16,
        /// Error register.
        register: u8,
        /// Manufacturer-specific bytes (a limit EMCY names the limit and the value in them).
        vendor: [u8; 5],
    },
}

fn sdo_detail(e: &ClientError) -> String {
    match *e {
        ClientError::ServerAbort(c) => {
            format!("module aborted with abort {:#010x} ({c:?})", c.code())
        }
        ClientError::LocalAbort(c) => format!("gave up with abort {:#010x} ({c:?})", c.code()),
    }
}

impl CyclicError {
    /// The error of a failed command of the machine.
    pub(super) fn from_machine(e: Error) -> Self {
        match e {
            Error::Sdo {
                node,
                serial,
                write,
                index,
                sub,
                error,
            } => CyclicError::Sdo {
                node: node.get(),
                serial,
                action: if write { "write" } else { "read" },
                index,
                sub,
                error,
            },
            Error::Length {
                node,
                serial,
                index,
                sub,
                expected,
                got,
            } => CyclicError::Length {
                node: node.get(),
                serial,
                index,
                sub,
                expected,
                got,
            },
            Error::RecordRefused {
                node,
                serial,
                status,
                reason,
            } => CyclicError::RecordRefused {
                node: node.get(),
                serial,
                status,
                reason,
            },
            Error::SerialMismatch {
                node,
                expected,
                found,
            } => CyclicError::SerialMismatch {
                node: node.get(),
                expected,
                found,
            },
            Error::NotEnabled {
                node,
                serial,
                statusword,
            } => CyclicError::NotEnabled {
                node: node.get(),
                serial,
                statusword,
            },
            Error::Timeout {
                action,
                node,
                serial,
                limit,
            } => CyclicError::Bus(BusError::Bound {
                what: format!(
                    "{} (node {}, serial {serial})",
                    action.describe(),
                    node.get()
                ),
                limit_ms: u64::try_from(limit.as_millis()).unwrap_or(u64::MAX),
            }),
            Error::Aborted => CyclicError::Bus(BusError::Interrupted),
        }
    }

    /// The error of a refused cycle command.
    pub(super) fn from_command(e: CommandError) -> Self {
        match e {
            CommandError::TorqueLength { expected, got } => {
                CyclicError::TorqueLength { expected, got }
            }
            CommandError::NonFinite { joint, node, value } => CyclicError::NonFiniteTorque {
                joint,
                node: node.get(),
                value,
            },
            CommandError::NotReady => CyclicError::Bus(BusError::Protocol {
                what: "cyclic master".into(),
                detail: "cycle refused: the master is not running (stopped or failed)".into(),
            }),
        }
    }
}

/// What a limit EMCY's manufacturer bytes say (`protocol::emcy::JointLimit::to_vendor`), or
/// nothing for other EMCYs.
fn emcy_detail(code: u16, register: u8, vendor: &[u8; 5]) -> String {
    let e = protocol::emcy::Emcy {
        error_code: code,
        error_register: register,
        vendor: *vendor,
    };
    match protocol::emcy::JointLimit::from_emcy(&e) {
        Some((l, v)) => format!(
            ": the firmware stopped the joint beyond {} plus its margin (measured {v} {})",
            l.name(),
            if l.is_position() {
                "rad or m"
            } else {
                "rad/s or m/s"
            }
        ),
        None => String::new(),
    }
}
