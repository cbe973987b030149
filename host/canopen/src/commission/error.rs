//! Why commissioning failed: every variant names the node, the serial when known, and the phase.

use std::fmt;

use protocol::record::{DecodeError, ValidationError};
use protocol::sdo::AbortCode;

use super::sdo::SdoFailure;
use crate::bus::BusError;
use modrob_model::SynthesisError;

/// Phases of the sequence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// NMT reset communication.
    Reset,
    /// LSS addressing.
    Addressing,
    /// Waiting for boot-ups.
    BootUp,
    /// Record upload.
    Upload,
    /// Heartbeat / PDO configuration.
    Configure,
    /// Supervision after commissioning.
    Watch,
}

impl fmt::Display for Phase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Phase::Reset => "reset",
            Phase::Addressing => "addressing",
            Phase::BootUp => "boot-up",
            Phase::Upload => "record upload",
            Phase::Configure => "configuration",
            Phase::Watch => "watch",
        })
    }
}

/// Why commissioning failed. Nothing was built.
#[derive(Debug, thiserror::Error)]
pub enum CommissionError {
    /// The bus backend failed (e.g. bus-off), a phase exceeded its bound
    /// ([`BusError::Bound`]) or a signal ended it ([`BusError::Interrupted`]).
    #[error("{phase}: {}", bus_message(source))]
    Bus {
        /// Phase.
        phase: Phase,
        /// Cause.
        source: BusError,
    },
    /// Two modules took node-ID `position` at once: their serials differ (0x1018:4 answered
    /// twice). A chain line is stuck high, or two modules share one enable line.
    #[error(
        "addressing: two modules took node-ID {position} at once (serials {} and {}): the chain line into one of them is stuck high, or two modules share an enable line",
        serials[0], serials[1]
    )]
    SeveralEnabled {
        /// The chain position both took.
        position: u8,
        /// The two serials.
        serials: [u32; 2],
    },
    /// Modules kept node-IDs from before behind position `position` and no un-configure
    /// reaches them.
    #[error(
        "addressing: the chain stops at position {position}, but {count} module(s) behind it kept node-IDs from before (lowest {first}) that no LSS un-configure reaches: the chain line into position {position} is stuck low or broken"
    )]
    Unreachable {
        /// First chain position no module took.
        position: u8,
        /// Lowest node-ID still configured.
        first: u8,
        /// Number of node-IDs still configured.
        count: u8,
    },
    /// Ordered mode: a module not in the given order answered.
    #[error(
        "addressing: a module with serial {serial} answered Fastscan but is not in the given order (left unconfigured)"
    )]
    NotInOrder {
        /// Its serial.
        serial: u32,
    },
    /// Ordered mode: Fastscan lost its module at every attempt.
    #[error(
        "addressing: Fastscan for position {position} lost its module's answers at every attempt (module unplugged, or the bus is disturbed)"
    )]
    FastscanLost {
        /// Modules configured so far + 1.
        position: u8,
    },
    /// More modules answered than the host handles.
    #[error("addressing: more than {capacity} modules answered")]
    TooMany {
        /// The limit.
        capacity: usize,
    },
    /// The serial 0x1018:4 was not a 4-byte value.
    #[error("addressing: node {node}: the serial 0x1018:4 has {len} byte(s), not 4")]
    BadSerial {
        /// Node.
        node: u8,
        /// Bytes received.
        len: usize,
    },
    /// Nobody answered LSS.
    #[error(
        "addressing: no unconfigured module answered LSS (nothing connected, no power, or the chain line into the first module is stuck low)"
    )]
    NoModules,
    /// Nobody answered LSS while the bus carried other traffic: the answers may have been
    /// crowded out (LSS answers, 0x7E4, lose arbitration to every lower identifier).
    #[error(
        "addressing: no unconfigured module answered LSS while the bus carried {frames} foreign frame(s) (ids {}{}): the bus is busy or a node floods it",
        ids.iter().map(|i| format!("{i:#05x}")).collect::<Vec<_>>().join(", "),
        if *frames as usize > ids.len() && ids.len() >= super::blocking::FOREIGN_IDS { ", …" } else { "" }
    )]
    NoAnswerBusBusy {
        /// Frames received during reset and addressing that were not LSS answers.
        frames: u64,
        /// Their identifiers, the first distinct ones (at most `blocking::FOREIGN_IDS`).
        ids: Vec<u32>,
    },
    /// Fewer (or more) modules than expected.
    #[error("addressing: found {found} module(s), expected {expected}{}", match last {
        Some((n, s)) if found < expected => format!("; the chain ends after node {n} (serial {s}): module {} is missing, unpowered, or the chain line from node {n} to it is stuck low/broken", n + 1),
        _ => String::new(),
    })]
    Missing {
        /// Modules found.
        found: usize,
        /// Modules expected.
        expected: usize,
        /// Last module found (node, serial).
        last: Option<(u8, u32)>,
    },
    /// Fastscan mode: serials of the given order that did not answer.
    #[error(
        "addressing: module(s) with serial {missing:?} of the given order did not answer LSS ({found} found)"
    )]
    MissingSerials {
        /// The serials.
        missing: Vec<u32>,
        /// Modules found.
        found: usize,
    },
    /// Two modules report the same serial.
    #[error("addressing: duplicate serial {serial} at nodes {} and {} — serials must be unique", nodes.0, nodes.1)]
    DuplicateSerial {
        /// The serial.
        serial: u32,
        /// The two nodes.
        nodes: (u8, u8),
    },
    /// An SDO transfer failed.
    #[error("{phase}: node {node} (serial {serial}), object {index:#06x}:{sub}: {failure}")]
    Sdo {
        /// Phase.
        phase: Phase,
        /// Node.
        node: u8,
        /// Serial.
        serial: u32,
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Cause.
        failure: SdoFailure,
    },
    /// A record does not decode (length, version, CRC, layout).
    #[error(
        "record upload: node {node} (serial {serial}): record of {len} bytes does not decode: {reason}"
    )]
    Record {
        /// Node.
        node: u8,
        /// Serial.
        serial: u32,
        /// Bytes received.
        len: usize,
        /// Cause (with byte offset).
        reason: DecodeError,
    },
    /// A record decodes but fails validation.
    #[error("record upload: node {node}: record fails validation: {error}")]
    Invalid {
        /// Node.
        node: u8,
        /// Serial (also in `error`).
        serial: u32,
        /// Cause (module, field, reason).
        error: ValidationError,
    },
    /// The record's identity differs from the module's 0x1018 identity.
    #[error(
        "record upload: node {node}: the record's serial {record_serial} differs from the module's 0x1018:4 serial {object_serial}"
    )]
    IdentityMismatch {
        /// Node.
        node: u8,
        /// Serial from 0x1018:4.
        object_serial: u32,
        /// Serial in the record.
        record_serial: u32,
    },
    /// A node reset (boot-up) after it was addressed.
    #[error(
        "{phase}: node {node} (serial {serial}) reset during commissioning (unexpected boot-up)"
    )]
    NodeReset {
        /// Node.
        node: u8,
        /// Serial.
        serial: u32,
        /// Phase.
        phase: Phase,
    },
    /// The records do not make an arm.
    #[error("synthesis: {0}")]
    Synthesis(#[from] SynthesisError),
    /// A failure on a wall-clock bus where timing matters (nobody answered, an SDO timeout, a
    /// bound, a confused pairing), with what the pump saw of the bus's timing: silence (probe on
    /// the wire, nobody answered within the window counted from its echo), late answers (how
    /// late) or a busy bus ([`super::timing::Diagnosis`]).
    #[error("{error} [timing: {timing}]")]
    Timed {
        /// The failure.
        error: Box<CommissionError>,
        /// The bus's timing.
        timing: super::timing::Diagnosis,
    },
}

impl CommissionError {
    /// `self` with the pump's timing diagnosis when it is about timing and there is one.
    pub fn with_timing(self, timing: Option<&super::timing::Diagnosis>) -> CommissionError {
        let about_timing = match &self {
            CommissionError::NoModules
            | CommissionError::NoAnswerBusBusy { .. }
            | CommissionError::Missing { .. }
            | CommissionError::IdentityMismatch { .. }
            | CommissionError::SeveralEnabled { .. } => true,
            CommissionError::Sdo { failure, .. } => matches!(
                failure,
                SdoFailure::Local {
                    code: AbortCode::Timeout,
                    ..
                }
            ),
            CommissionError::Bus { source, .. } => matches!(source, BusError::Bound { .. }),
            _ => false,
        };
        match timing {
            Some(t) if about_timing && t.is_informative() => CommissionError::Timed {
                error: Box::new(self),
                timing: t.clone(),
            },
            _ => self,
        }
    }

    /// The failure itself (without a timing diagnosis).
    pub fn inner(&self) -> &CommissionError {
        match self {
            CommissionError::Timed { error, .. } => error.inner(),
            e => e,
        }
    }
}

fn bus_message(e: &BusError) -> String {
    match e {
        BusError::Interrupted | BusError::Bound { .. } => e.to_string(),
        e => format!("bus failure: {e}"),
    }
}

impl CommissionError {
    /// Whether restarting the whole sequence can cure it: a node that reset, a module lost
    /// during Fastscan, an SDO timeout (a module that rebooted unconfigured).
    pub fn is_retryable(&self) -> bool {
        matches!(
            self.inner(),
            CommissionError::NodeReset { .. }
                | CommissionError::FastscanLost { .. }
                | CommissionError::Sdo {
                    failure: SdoFailure::Local {
                        code: AbortCode::Timeout,
                        ..
                    },
                    ..
                }
        )
    }

    /// The node the error is about, if one.
    pub fn node(&self) -> Option<u8> {
        match self.inner() {
            CommissionError::BadSerial { node, .. }
            | CommissionError::Sdo { node, .. }
            | CommissionError::Record { node, .. }
            | CommissionError::Invalid { node, .. }
            | CommissionError::IdentityMismatch { node, .. }
            | CommissionError::NodeReset { node, .. } => Some(*node),
            _ => None,
        }
    }
}
