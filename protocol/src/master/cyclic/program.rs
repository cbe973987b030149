//! The per-joint SDO programs of the cyclic master: which objects each phase reads and writes,
//! step by step (no allocation: an [`Op`] is computed from the step number).

use crate::cia402::Command;
use crate::pdo::torque_rpdo_mapping;
use crate::profile;

use super::TpdoLayout;

/// Mode of operation written to 0x6060: cyclic synchronous torque (CiA 402).
pub const MODE_CST: u8 = 10;

/// A phase's program, run on every joint (each joint's on its own SDO client, concurrently).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Program {
    /// Refusal check: 0x2004 module status, 0x1018:4 serial.
    Check,
    /// PDO configuration, mode, 0x1016 consumer of the host heartbeat.
    Setup,
    /// CiA 402 enable after configuration: shutdown → switch on → enable operation, statusword.
    Enable,
    /// Re-enable after a quick stop or fault: disable voltage, fault reset, then as `Enable`.
    Reenable,
    /// Quick stop then disable voltage (NMT stays operational).
    QuickStop,
    /// Disable voltage (after a failed enable).
    Disable,
    /// Quick stop, disable voltage, 0x1016:1 = 0 (heartbeat consumer off).
    Stop,
}

impl Program {
    /// Runs on every joint at once. No program does: the modules share one receive path for
    /// every frame on the bus, and a burst of concurrent SDO exchanges to several nodes (plus
    /// the started nodes' TPDOs) costs them requests — each one a client timeout and a retry.
    /// Joint by joint in chain order, as a module sees only its own exchange at a time.
    pub const fn concurrent(self) -> bool {
        false
    }

    /// A failed transfer ends the whole program (`false`: the joint's next step runs anyway —
    /// the stopping programs try everything).
    pub const fn fail_fast(self) -> bool {
        matches!(
            self,
            Program::Check | Program::Setup | Program::Enable | Program::Reenable
        )
    }
}

/// What a read's value is checked against.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Read {
    /// 0x2004 module status: record state and torque refusal.
    Status,
    /// 0x1018:4 serial: must be the commissioned one.
    Serial,
    /// 0x2006 encoder counts per revolution.
    CountsPerRev,
    /// 0x6041 statusword: must be *Operation enabled*.
    Statusword,
}

/// One SDO transfer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// Expedited download of `len` bytes of `data`.
    Write {
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Little-endian value.
        data: [u8; 4],
        /// Bytes of `data` (1, 2 or 4).
        len: u8,
    },
    /// Upload of a `size`-byte value, checked by `check`.
    Read {
        /// Object.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Expected size, bytes.
        size: u8,
        /// What the value means.
        check: Read,
    },
}

impl Op {
    /// (index, sub) of the transfer.
    pub const fn object(&self) -> (u16, u8) {
        match *self {
            Op::Write { index, sub, .. } | Op::Read { index, sub, .. } => (index, sub),
        }
    }
}

const fn w8(index: u16, sub: u8, v: u8) -> Op {
    Op::Write {
        index,
        sub,
        data: [v, 0, 0, 0],
        len: 1,
    }
}

const fn w16(index: u16, sub: u8, v: u16) -> Op {
    let b = v.to_le_bytes();
    Op::Write {
        index,
        sub,
        data: [b[0], b[1], 0, 0],
        len: 2,
    }
}

const fn w32(index: u16, sub: u8, v: u32) -> Op {
    Op::Write {
        index,
        sub,
        data: v.to_le_bytes(),
        len: 4,
    }
}

const fn cw(c: Command) -> Op {
    w16(profile::CONTROLWORD, 0, c.controlword())
}

const STATUSWORD: Op = Op::Read {
    index: profile::STATUSWORD,
    sub: 0,
    size: 2,
    check: Read::Statusword,
};

/// What [`Program::Setup`] needs to know about one joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SetupOf {
    /// COB-ID of the joint's torque group RPDO (`0x200 +` node of the group's first joint).
    pub rpdo_cob_id: u16,
    /// Slot of the joint in the group frame (0..=3).
    pub slot: u8,
    /// TPDO content.
    pub layout: TpdoLayout,
    /// 0x1016:1 value: `host << 16 | consumer time ms`.
    pub consumer: u32,
}

/// Step `step` of `program` for a joint (`None`: the program is done for it).
pub fn op(program: Program, step: u8, setup: &SetupOf) -> Option<Op> {
    let s = usize::from(step);
    match program {
        Program::Check => [
            Op::Read {
                index: profile::STATUS,
                sub: 0,
                size: 4,
                check: Read::Status,
            },
            Op::Read {
                index: profile::IDENTITY,
                sub: profile::IDENTITY_SERIAL,
                size: 4,
                check: Read::Serial,
            },
        ]
        .get(s)
        .copied(),
        Program::Setup => setup_op(s, setup),
        Program::Enable => [
            cw(Command::Shutdown),
            cw(Command::SwitchOn),
            cw(Command::EnableOperation),
            STATUSWORD,
        ]
        .get(s)
        .copied(),
        Program::Reenable => [
            cw(Command::DisableVoltage),
            cw(Command::FaultReset),
            cw(Command::Shutdown),
            cw(Command::SwitchOn),
            cw(Command::EnableOperation),
            STATUSWORD,
        ]
        .get(s)
        .copied(),
        Program::QuickStop => [cw(Command::QuickStop), cw(Command::DisableVoltage)]
            .get(s)
            .copied(),
        Program::Disable => [cw(Command::DisableVoltage)].get(s).copied(),
        Program::Stop => [
            cw(Command::QuickStop),
            cw(Command::DisableVoltage),
            w32(profile::CONSUMER_HEARTBEAT, 1, 0),
        ]
        .get(s)
        .copied(),
    }
}

/// The PDO configuration of one joint, in order (the RPDO and TPDO mappings are disabled by
/// writing 0 entries first and enabled by writing their count last, CiA 301 §7.4.8).
fn setup_op(s: usize, c: &SetupOf) -> Option<Op> {
    let mut ops: heapless::Vec<Op, 20> = heapless::Vec::new();
    let mut push = |o: Op| {
        let _ = ops.push(o);
    };
    push(Op::Read {
        index: profile::COUNTS_PER_REV,
        sub: 0,
        size: 4,
        check: Read::CountsPerRev,
    });
    push(w32(
        profile::RPDO1_COMM,
        profile::PDO_COB_ID,
        u32::from(c.rpdo_cob_id),
    ));
    push(w8(profile::RPDO1_COMM, profile::PDO_TRANSMISSION_TYPE, 1));
    push(w8(profile::RPDO1_MAP, 0, 0));
    let map = torque_rpdo_mapping(c.slot);
    for (k, e) in map.entries().iter().enumerate() {
        push(w32(profile::RPDO1_MAP, k as u8 + 1, e.to_u32()));
    }
    push(w8(profile::RPDO1_MAP, 0, map.entries().len() as u8));
    push(w8(profile::TPDO1_COMM, profile::PDO_TRANSMISSION_TYPE, 1));
    push(w8(profile::TPDO1_MAP, 0, 0));
    push(w32(profile::TPDO1_MAP, 1, profile::MAP_POSITION));
    let count = match c.layout {
        TpdoLayout::PositionVelocity => {
            push(w32(profile::TPDO1_MAP, 2, profile::MAP_VELOCITY));
            2
        }
        TpdoLayout::PositionOnly => 1,
    };
    push(w8(profile::TPDO1_MAP, 0, count));
    push(w8(profile::MODES_OF_OPERATION, 0, MODE_CST));
    push(w32(profile::CONSUMER_HEARTBEAT, 1, c.consumer));
    ops.get(s).copied()
}

/// Why a module's 0x2004 status refuses torque (`None`: it does not).
pub fn refusal_reason(status: u32) -> Option<&'static str> {
    use profile::status;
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
