//! Why commissioning failed: every variant names the node, the serial when known, and the phase.

use std::fmt;

use protocol::record::{DecodeError, ValidationError};
use protocol::sdo::AbortCode;

use super::addressing::{AddressingError, Assigned};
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
    /// LSS addressing failed.
    #[error("addressing: {0}")]
    Addressing(AddressingError),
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
        if *frames as usize > ids.len() && ids.len() >= super::link::FOREIGN_IDS { ", …" } else { "" }
    )]
    NoAnswerBusBusy {
        /// Frames received during reset and addressing that were not LSS answers.
        frames: u64,
        /// Their identifiers, the first distinct ones (at most `link::FOREIGN_IDS`).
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
    /// An addressed node sent no boot-up.
    #[error("boot-up: node {node} (serial {serial}) got its node-ID but sent no boot-up")]
    NoBootUp {
        /// Node.
        node: u8,
        /// Serial.
        serial: u32,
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
    /// The record's identity differs from the module's LSS address.
    #[error(
        "record upload: node {node}: record identity {record} differs from the module's LSS address {lss} (vendor/product/revision/serial)"
    )]
    IdentityMismatch {
        /// Node.
        node: u8,
        /// LSS address.
        lss: String,
        /// Record identity.
        record: String,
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
}

fn bus_message(e: &BusError) -> String {
    match e {
        BusError::Interrupted | BusError::Bound { .. } => e.to_string(),
        e => format!("bus failure: {e}"),
    }
}

impl CommissionError {
    pub(crate) fn from_addressing(e: AddressingError) -> Self {
        match e {
            AddressingError::Bus(source) => CommissionError::Bus {
                phase: Phase::Addressing,
                source,
            },
            e => CommissionError::Addressing(e),
        }
    }

    pub(crate) fn sdo(phase: Phase, a: &Assigned, index: u16, sub: u8, e: SdoFailure) -> Self {
        match e {
            SdoFailure::Bus(source) => CommissionError::Bus { phase, source },
            failure => CommissionError::Sdo {
                phase,
                node: a.node.get(),
                serial: a.address.serial,
                index,
                sub,
                failure,
            },
        }
    }

    /// Whether restarting the whole sequence can cure it: a node that reset, a module lost
    /// during Fastscan, a missing boot-up, an SDO timeout (a module that rebooted unconfigured).
    pub fn is_retryable(&self) -> bool {
        matches!(
            self,
            CommissionError::NodeReset { .. }
                | CommissionError::NoBootUp { .. }
                | CommissionError::Addressing(AddressingError::Lost { .. })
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
        match self {
            CommissionError::NoBootUp { node, .. }
            | CommissionError::Sdo { node, .. }
            | CommissionError::Record { node, .. }
            | CommissionError::Invalid { node, .. }
            | CommissionError::IdentityMismatch { node, .. }
            | CommissionError::NodeReset { node, .. } => Some(*node),
            _ => None,
        }
    }
}
