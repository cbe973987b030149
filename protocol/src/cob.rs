//! COB-ID layout of the CiA 301 predefined connection set (11-bit identifiers).
//!
//! A COB-ID is `function_code << 7 | node_id`: a 4-bit function code and a 7-bit node-ID 1..=127.
//! Broadcast objects (NMT 0x000, SYNC 0x080, TIME 0x100) and the LSS pair (0x7E4/0x7E5) carry no node-ID.

/// A CANopen node-ID, 1..=127. (0 means "all nodes" only inside NMT commands; 0xFF means "unconfigured"
/// only inside LSS — neither is a `NodeId`.)
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct NodeId(u8);

impl NodeId {
    /// `None` unless `1 <= id <= 127`.
    pub const fn new(id: u8) -> Option<Self> {
        if id >= 1 && id <= 127 {
            Some(NodeId(id))
        } else {
            None
        }
    }

    /// The raw value, 1..=127.
    pub const fn get(self) -> u8 {
        self.0
    }
}

/// COB-ID of NMT module control (host → all nodes).
pub const NMT: u16 = 0x000;
/// Default COB-ID of SYNC (object 0x1005).
pub const SYNC: u16 = 0x080;
/// COB-ID of TIME.
pub const TIME: u16 = 0x100;
/// LSS slave → master.
pub const LSS_SLAVE_TO_MASTER: u16 = 0x7E4;
/// LSS master → slave.
pub const LSS_MASTER_TO_SLAVE: u16 = 0x7E5;

/// The 4-bit function codes (COB-ID bits 10..7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum FunctionCode {
    /// NMT module control (0x000).
    Nmt = 0x0,
    /// SYNC (0x080) or EMCY (0x080 + node).
    SyncEmcy = 0x1,
    /// TIME (0x100).
    Time = 0x2,
    /// TPDO1 (0x180 + node).
    Tpdo1 = 0x3,
    /// RPDO1 (0x200 + node).
    Rpdo1 = 0x4,
    /// TPDO2.
    Tpdo2 = 0x5,
    /// RPDO2.
    Rpdo2 = 0x6,
    /// TPDO3.
    Tpdo3 = 0x7,
    /// RPDO3.
    Rpdo3 = 0x8,
    /// TPDO4.
    Tpdo4 = 0x9,
    /// RPDO4.
    Rpdo4 = 0xA,
    /// SDO server → client (0x580 + node).
    SdoTx = 0xB,
    /// SDO client → server (0x600 + node).
    SdoRx = 0xC,
    /// NMT error control: heartbeat, boot-up (0x700 + node).
    NmtErrorControl = 0xE,
}

impl FunctionCode {
    /// The COB-ID of this function for `node`.
    pub const fn cob_id(self, node: NodeId) -> u16 {
        ((self as u16) << 7) | node.0 as u16
    }
}

/// SDO server → client COB-ID (0x580 + node).
pub const fn sdo_tx(node: NodeId) -> u16 {
    FunctionCode::SdoTx.cob_id(node)
}
/// SDO client → server COB-ID (0x600 + node).
pub const fn sdo_rx(node: NodeId) -> u16 {
    FunctionCode::SdoRx.cob_id(node)
}
/// Heartbeat / boot-up COB-ID (0x700 + node).
pub const fn heartbeat(node: NodeId) -> u16 {
    FunctionCode::NmtErrorControl.cob_id(node)
}
/// EMCY COB-ID (0x080 + node).
pub const fn emcy(node: NodeId) -> u16 {
    FunctionCode::SyncEmcy.cob_id(node)
}
/// Default TPDO `n` (1..=4) COB-ID: 0x180, 0x280, 0x380, 0x480 + node. `None` for other `n`.
pub const fn tpdo(n: u8, node: NodeId) -> Option<u16> {
    if n >= 1 && n <= 4 {
        Some(0x180 + 0x100 * (n as u16 - 1) + node.0 as u16)
    } else {
        None
    }
}
/// Default RPDO `n` (1..=4) COB-ID: 0x200, 0x300, 0x400, 0x500 + node. `None` for other `n`.
pub const fn rpdo(n: u8, node: NodeId) -> Option<u16> {
    if n >= 1 && n <= 4 {
        Some(0x200 + 0x100 * (n as u16 - 1) + node.0 as u16)
    } else {
        None
    }
}

/// What a received 11-bit COB-ID means in the predefined connection set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Cob {
    /// NMT module control.
    Nmt,
    /// SYNC.
    Sync,
    /// TIME.
    Time,
    /// EMCY from a node.
    Emcy(NodeId),
    /// TPDO `n` (1..=4) from a node.
    Tpdo(u8, NodeId),
    /// RPDO `n` (1..=4) to a node.
    Rpdo(u8, NodeId),
    /// SDO response from a node's server.
    SdoTx(NodeId),
    /// SDO request to a node's server.
    SdoRx(NodeId),
    /// Heartbeat / boot-up of a node.
    Heartbeat(NodeId),
    /// LSS slave → master.
    LssSlave,
    /// LSS master → slave.
    LssMaster,
    /// Anything else (kept, not dropped).
    Unknown(u16),
}

impl Cob {
    /// Classify a COB-ID (bits above 10 make it `Unknown`).
    pub const fn classify(cob_id: u16) -> Cob {
        match cob_id {
            NMT => return Cob::Nmt,
            SYNC => return Cob::Sync,
            TIME => return Cob::Time,
            LSS_SLAVE_TO_MASTER => return Cob::LssSlave,
            LSS_MASTER_TO_SLAVE => return Cob::LssMaster,
            _ => {}
        }
        if cob_id > 0x7FF {
            return Cob::Unknown(cob_id);
        }
        let Some(node) = NodeId::new((cob_id & 0x7F) as u8) else {
            return Cob::Unknown(cob_id);
        };
        match cob_id >> 7 {
            0x1 => Cob::Emcy(node),
            0x3 => Cob::Tpdo(1, node),
            0x4 => Cob::Rpdo(1, node),
            0x5 => Cob::Tpdo(2, node),
            0x6 => Cob::Rpdo(2, node),
            0x7 => Cob::Tpdo(3, node),
            0x8 => Cob::Rpdo(3, node),
            0x9 => Cob::Tpdo(4, node),
            0xA => Cob::Rpdo(4, node),
            0xB => Cob::SdoTx(node),
            0xC => Cob::SdoRx(node),
            0xE => Cob::Heartbeat(node),
            _ => Cob::Unknown(cob_id),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_id_range() {
        assert!(NodeId::new(0).is_none());
        assert!(NodeId::new(128).is_none());
        assert_eq!(NodeId::new(127).map(NodeId::get), Some(127));
    }

    #[test]
    fn predefined_connection_set() {
        let n = NodeId::new(5).unwrap();
        assert_eq!(sdo_tx(n), 0x585);
        assert_eq!(sdo_rx(n), 0x605);
        assert_eq!(heartbeat(n), 0x705);
        assert_eq!(emcy(n), 0x085);
        assert_eq!(tpdo(1, n), Some(0x185));
        assert_eq!(tpdo(4, n), Some(0x485));
        assert_eq!(rpdo(2, n), Some(0x305));
        assert_eq!(rpdo(5, n), None);
        assert_eq!(Cob::classify(0x585), Cob::SdoTx(n));
        assert_eq!(Cob::classify(0x385), Cob::Tpdo(3, n));
        assert_eq!(Cob::classify(0x500 + 5), Cob::Rpdo(4, n));
        assert_eq!(Cob::classify(0x080), Cob::Sync);
        assert_eq!(Cob::classify(0x7E5), Cob::LssMaster);
        assert_eq!(Cob::classify(0x680), Cob::Unknown(0x680));
        assert_eq!(Cob::classify(0x7E6), Cob::Unknown(0x7E6));
    }
}
