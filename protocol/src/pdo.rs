//! PDO (process data objects, CiA 301 §7.2.2): mapping records, bit-exact packing, transmission types,
//! and modrob's multi-joint torque RPDO.
//!
//! # Packing
//! Mapped objects are laid end to end, LSB first: entry k occupies frame bits `[o_k, o_k + len_k)` with
//! `o_k = Σ_{j<k} len_j`, and frame bit p is bit `p % 8` of byte `p / 8` (so a 16-bit value at bit 0 is
//! the usual little-endian u16 in bytes 0–1). At most 64 bits (8 bytes) per PDO.
//!
//! # Multi-joint torque RPDO (modrob layout)
//! One frame carries the torque set-points of up to 4 consecutive joints as `i16` each (0x6071 target
//! torque, ‰ of rated torque): bytes `2s..2s+2` hold slot `s`. Chain position k (node-ID k, see
//! [`crate::lss`]) belongs to group `g = (k − 1) / 4` at slot `s = (k − 1) % 4`; all members of a group
//! listen on one COB-ID, `0x200 + 4g + 1` (the default RPDO1 COB-ID of the group's first node), written
//! to their 0x1400:1. Each node maps only its slice by an *offset*: `s` dummy INTEGER16 entries
//! (index 0x0003, CiA 301 dummy mapping) followed by 0x6071:00/16 — a standard mapping any CANopen tool
//! can read back. A 6-joint arm thus needs two frames per cycle instead of six. See
//! [`TorqueGroup`] and [`torque_rpdo_mapping`].

use crate::cob::NodeId;
use crate::sdo::AbortCode;

/// One mapping entry (object 0x1600+/0x1A00+ sub 1..=8): `index << 16 | sub << 8 | bit length`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MappingEntry {
    /// Object index (0x0001..=0x0007 are dummy entries of that data type).
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Length in bits (1..=64).
    pub bits: u8,
}

impl MappingEntry {
    /// From the 32-bit mapping value.
    pub const fn from_u32(v: u32) -> Self {
        MappingEntry {
            index: (v >> 16) as u16,
            sub: (v >> 8) as u8,
            bits: v as u8,
        }
    }
    /// The 32-bit mapping value.
    pub const fn to_u32(self) -> u32 {
        (self.index as u32) << 16 | (self.sub as u32) << 8 | self.bits as u32
    }
    /// A dummy entry (its data is skipped on reception).
    pub const fn is_dummy(self) -> bool {
        self.index >= 0x0001 && self.index <= 0x0007
    }
}

/// A validated PDO mapping of up to 8 entries and 64 bits.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PdoMapping {
    entries: heapless::Vec<MappingEntry, 8>,
    bits: u32,
}

/// Errors of mapping and packing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum PdoError {
    /// More than 8 entries or more than 64 bits (SDO abort 0x0604_0042).
    LengthExceeded,
    /// An entry with 0 or more than 64 bits.
    BadEntry(MappingEntry),
    /// A received PDO shorter than the mapping (EMCY 0x8210): needed, got bytes.
    TooShort {
        /// Bytes the mapping needs.
        need: usize,
        /// Bytes received.
        got: usize,
    },
    /// `values` has the wrong number of elements.
    ValueCount,
}

impl PdoError {
    /// The SDO abort code to answer a mapping write with.
    pub const fn abort_code(self) -> AbortCode {
        match self {
            PdoError::LengthExceeded => AbortCode::PdoLengthExceeded,
            PdoError::BadEntry(_) => AbortCode::NotMappable,
            _ => AbortCode::ParameterIncompatible,
        }
    }
}

impl PdoMapping {
    /// Validate a mapping.
    pub fn new(entries: &[MappingEntry]) -> Result<Self, PdoError> {
        let mut v = heapless::Vec::new();
        let mut bits = 0u32;
        for &e in entries {
            if e.bits == 0 || e.bits > 64 {
                return Err(PdoError::BadEntry(e));
            }
            bits += u32::from(e.bits);
            v.push(e).map_err(|_| PdoError::LengthExceeded)?;
        }
        if bits > 64 {
            return Err(PdoError::LengthExceeded);
        }
        Ok(PdoMapping { entries: v, bits })
    }

    /// The entries.
    pub fn entries(&self) -> &[MappingEntry] {
        &self.entries
    }

    /// Bytes on the wire, ⌈bits / 8⌉.
    pub fn byte_len(&self) -> usize {
        self.bits.div_ceil(8) as usize
    }

    /// Bit offset of entry `k` in the frame.
    pub fn bit_offset(&self, k: usize) -> Option<u32> {
        (k < self.entries.len()).then(|| self.entries[..k].iter().map(|e| u32::from(e.bits)).sum())
    }

    /// Pack one value per entry (low `bits` of each; signed values as two's complement) into `out`;
    /// returns the frame length. Bytes past it are zero.
    pub fn pack(&self, values: &[u64], out: &mut [u8; 8]) -> Result<usize, PdoError> {
        if values.len() != self.entries.len() {
            return Err(PdoError::ValueCount);
        }
        let mut acc: u128 = 0;
        let mut off = 0u32;
        for (e, &v) in self.entries.iter().zip(values) {
            acc |= u128::from(v & mask(e.bits)) << off;
            off += u32::from(e.bits);
        }
        *out = (acc as u64).to_le_bytes();
        Ok(self.byte_len())
    }

    /// Unpack a received PDO into one value per entry (dummies included; callers skip them).
    /// Longer frames are accepted (extra bytes ignored), shorter ones are an error.
    pub fn unpack(&self, data: &[u8], values: &mut [u64]) -> Result<(), PdoError> {
        if values.len() != self.entries.len() {
            return Err(PdoError::ValueCount);
        }
        if data.len() < self.byte_len() {
            return Err(PdoError::TooShort {
                need: self.byte_len(),
                got: data.len(),
            });
        }
        let mut b = [0u8; 8];
        let n = data.len().min(8);
        b[..n].copy_from_slice(&data[..n]);
        let acc = u64::from_le_bytes(b);
        let mut off = 0u32;
        for (e, v) in self.entries.iter().zip(values.iter_mut()) {
            *v = acc.checked_shr(off).unwrap_or(0) & mask(e.bits);
            off += u32::from(e.bits);
        }
        Ok(())
    }
}

const fn mask(bits: u8) -> u64 {
    if bits >= 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    }
}

/// Interpret the low `bits` of `v` as a two's-complement signed number.
pub const fn sign_extend(v: u64, bits: u8) -> i64 {
    if bits == 0 || bits >= 64 {
        return v as i64;
    }
    let shift = 64 - bits as u32;
    ((v << shift) as i64) >> shift
}

/// PDO transmission type (0x1400+/0x1800+ sub 2).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TransmissionType {
    /// 0: synchronous, acyclic — on the next SYNC after an event.
    SyncAcyclic,
    /// 1..=240: synchronous, every n-th SYNC.
    SyncCyclic(u8),
    /// 252: synchronous, RTR only.
    SyncRtr,
    /// 253: asynchronous, RTR only.
    AsyncRtr,
    /// 254: event-driven, manufacturer specific.
    EventManufacturer,
    /// 255: event-driven, device profile.
    EventProfile,
    /// 241..=251 reserved, kept.
    Reserved(u8),
}

impl TransmissionType {
    /// From the object value.
    pub const fn from_u8(v: u8) -> Self {
        match v {
            0 => TransmissionType::SyncAcyclic,
            1..=240 => TransmissionType::SyncCyclic(v),
            252 => TransmissionType::SyncRtr,
            253 => TransmissionType::AsyncRtr,
            254 => TransmissionType::EventManufacturer,
            255 => TransmissionType::EventProfile,
            r => TransmissionType::Reserved(r),
        }
    }
    /// The object value.
    pub const fn to_u8(self) -> u8 {
        match self {
            TransmissionType::SyncAcyclic => 0,
            TransmissionType::SyncCyclic(n) => n,
            TransmissionType::SyncRtr => 252,
            TransmissionType::AsyncRtr => 253,
            TransmissionType::EventManufacturer => 254,
            TransmissionType::EventProfile => 255,
            TransmissionType::Reserved(r) => r,
        }
    }
    /// Driven by SYNC (RPDO data is applied at the next SYNC, TPDOs sent on SYNC).
    pub const fn is_synchronous(self) -> bool {
        matches!(
            self,
            TransmissionType::SyncAcyclic
                | TransmissionType::SyncCyclic(_)
                | TransmissionType::SyncRtr
        )
    }
}

/// Decides when a TPDO goes out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TpdoTrigger {
    ttype: TransmissionType,
    syncs: u8,
    event: bool,
}

impl TpdoTrigger {
    /// A trigger for `ttype`.
    pub const fn new(ttype: TransmissionType) -> Self {
        TpdoTrigger {
            ttype,
            syncs: 0,
            event: false,
        }
    }
    /// The application's data changed (relevant for acyclic and event-driven types).
    pub fn mark_event(&mut self) {
        self.event = true;
    }
    /// A SYNC arrived: should the TPDO be sent now?
    pub fn on_sync(&mut self) -> bool {
        match self.ttype {
            TransmissionType::SyncAcyclic => core::mem::take(&mut self.event),
            TransmissionType::SyncCyclic(n) => {
                self.syncs += 1;
                if self.syncs >= n {
                    self.syncs = 0;
                    true
                } else {
                    false
                }
            }
            _ => false,
        }
    }
    /// Outside SYNC: should an event-driven TPDO be sent now?
    pub fn poll_event_driven(&mut self) -> bool {
        matches!(
            self.ttype,
            TransmissionType::EventManufacturer | TransmissionType::EventProfile
        ) && core::mem::take(&mut self.event)
    }
}

/// Holds a received synchronous RPDO until the next SYNC (asynchronous ones pass straight through).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RpdoLatch {
    ttype: TransmissionType,
    pending: Option<([u8; 8], u8)>,
}

impl RpdoLatch {
    /// A latch for `ttype`.
    pub const fn new(ttype: TransmissionType) -> Self {
        RpdoLatch {
            ttype,
            pending: None,
        }
    }
    /// An RPDO frame arrived. Returns the data to apply now (asynchronous types) or `None` (held).
    pub fn on_frame(&mut self, data: &[u8]) -> Option<([u8; 8], u8)> {
        let mut b = [0u8; 8];
        let n = data.len().min(8);
        b[..n].copy_from_slice(&data[..n]);
        if self.ttype.is_synchronous() {
            self.pending = Some((b, n as u8));
            None
        } else {
            Some((b, n as u8))
        }
    }
    /// A SYNC arrived: the held data (the latest received), if any.
    pub fn on_sync(&mut self) -> Option<([u8; 8], u8)> {
        self.pending.take()
    }
}

/// Target torque 0x6071:00 as a 16-bit mapping entry.
pub const TARGET_TORQUE: MappingEntry = MappingEntry {
    index: 0x6071,
    sub: 0,
    bits: 16,
};
/// INTEGER16 dummy entry (skips 16 bits).
pub const DUMMY_I16: MappingEntry = MappingEntry {
    index: 0x0003,
    sub: 0,
    bits: 16,
};

/// Where a node's torque lives in the multi-joint torque RPDO (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TorqueGroup {
    /// COB-ID shared by the group, `0x200 + 4g + 1`.
    pub cob_id: u16,
    /// Slot 0..=3 in the frame (bytes `2·slot..2·slot+2`).
    pub slot: u8,
}

impl TorqueGroup {
    /// Joints per frame.
    pub const JOINTS_PER_FRAME: usize = 4;

    /// Group and slot of chain position `node` (node-ID k = k-th module).
    pub const fn of(node: NodeId) -> Self {
        let k = node.get() as u16 - 1;
        TorqueGroup {
            cob_id: 0x200 + 4 * (k / 4) + 1,
            slot: (k % 4) as u8,
        }
    }

    /// Host side: encode the torques (‰ of rated torque) of one group, `torques.len()` ≤ 4; `None` if longer.
    pub fn encode(cob_id: u16, torques: &[i16]) -> Option<crate::wire::CanFrame> {
        if torques.len() > Self::JOINTS_PER_FRAME {
            return None;
        }
        let mut b = [0u8; 8];
        for (i, t) in torques.iter().enumerate() {
            b[2 * i..2 * i + 2].copy_from_slice(&t.to_le_bytes());
        }
        crate::wire::CanFrame::new_standard(cob_id, &b[..2 * torques.len()])
    }
}

/// The RPDO mapping of a node at `slot` (0..=3): `slot` INTEGER16 dummies, then 0x6071:00/16.
pub fn torque_rpdo_mapping(slot: u8) -> PdoMapping {
    let mut e: heapless::Vec<MappingEntry, 4> = heapless::Vec::new();
    for _ in 0..slot.min(3) {
        let _ = e.push(DUMMY_I16);
    }
    let _ = e.push(TARGET_TORQUE);
    // At most 4 × 16 bits: always valid.
    PdoMapping::new(&e).unwrap_or(PdoMapping {
        entries: heapless::Vec::new(),
        bits: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entry_u32_layout() {
        let e = MappingEntry::from_u32(0x6071_0010);
        assert_eq!(e, TARGET_TORQUE);
        assert_eq!(e.to_u32(), 0x6071_0010);
        assert!(DUMMY_I16.is_dummy() && !e.is_dummy());
    }

    #[test]
    fn pack_unpack_bit_exact() {
        // statusword u16, 3-bit field, 1-bit flag, i32 → 52 bits, 7 bytes.
        let m = PdoMapping::new(&[
            MappingEntry {
                index: 0x6041,
                sub: 0,
                bits: 16,
            },
            MappingEntry {
                index: 0x2100,
                sub: 1,
                bits: 3,
            },
            MappingEntry {
                index: 0x2100,
                sub: 2,
                bits: 1,
            },
            MappingEntry {
                index: 0x6064,
                sub: 0,
                bits: 32,
            },
        ])
        .unwrap();
        assert_eq!(m.byte_len(), 7);
        assert_eq!(m.bit_offset(3), Some(20));
        let mut out = [0u8; 8];
        let pos = -2i32 as u32 as u64;
        assert_eq!(m.pack(&[0x1237, 0b101, 1, pos], &mut out), Ok(7));
        // Hand-computed: byte0-1 = 0x1237 LE; bits 16..18 = 101, bit 19 = 1 → byte2 low nibble 0xD;
        // i32 -2 = 0xFFFFFFFE from bit 20: byte2 high nibble 0xE, bytes 3..5 0xFF, byte 6 low nibble 0xF.
        assert_eq!(out, [0x37, 0x12, 0xED, 0xFF, 0xFF, 0xFF, 0x0F, 0x00]);
        let mut v = [0u64; 4];
        m.unpack(&out[..7], &mut v).unwrap();
        assert_eq!(v, [0x1237, 0b101, 1, pos]);
        assert_eq!(sign_extend(v[3], 32), -2);
        assert_eq!(
            m.unpack(&out[..6], &mut v),
            Err(PdoError::TooShort { need: 7, got: 6 })
        );
        let too_long = [MappingEntry {
            index: 0x2000,
            sub: 0,
            bits: 32,
        }; 3];
        assert_eq!(PdoMapping::new(&too_long), Err(PdoError::LengthExceeded));
        assert_eq!(PdoError::LengthExceeded.abort_code().code(), 0x0604_0042);
    }

    #[test]
    fn transmission_types_and_sync() {
        for v in 0..=255u8 {
            assert_eq!(TransmissionType::from_u8(v).to_u8(), v);
        }
        let mut t = TpdoTrigger::new(TransmissionType::SyncCyclic(3));
        let fired: [bool; 6] = core::array::from_fn(|_| t.on_sync());
        assert_eq!(fired, [false, false, true, false, false, true]);
        let mut a = TpdoTrigger::new(TransmissionType::SyncAcyclic);
        assert!(!a.on_sync());
        a.mark_event();
        assert!(a.on_sync() && !a.on_sync());
        let mut l = RpdoLatch::new(TransmissionType::SyncCyclic(1));
        assert_eq!(l.on_frame(&[1, 2]), None);
        assert_eq!(l.on_frame(&[3, 4]), None);
        assert_eq!(
            l.on_sync(),
            Some(([3, 4, 0, 0, 0, 0, 0, 0], 2)),
            "latest data applied at SYNC"
        );
        assert_eq!(l.on_sync(), None);
        let mut e = RpdoLatch::new(TransmissionType::EventProfile);
        assert_eq!(e.on_frame(&[9]), Some(([9, 0, 0, 0, 0, 0, 0, 0], 1)));
    }

    #[test]
    fn multi_joint_torque_frame() {
        let torques = [100i16, -200, 300, -32768, 7, -1];
        // Host: group 0 = nodes 1..4, group 1 = nodes 5, 6.
        let f0 = TorqueGroup::encode(0x201, &torques[..4]).unwrap();
        let f1 = TorqueGroup::encode(0x205, &torques[4..]).unwrap();
        assert_eq!(f1.payload(), &[7, 0, 0xFF, 0xFF]);
        for k in 1..=6u8 {
            let g = TorqueGroup::of(NodeId::new(k).unwrap());
            let f = if g.cob_id == 0x201 { &f0 } else { &f1 };
            assert_eq!(f.cob_id(), Some(g.cob_id));
            let m = torque_rpdo_mapping(g.slot);
            let mut v = [0u64; 4];
            let v = &mut v[..m.entries().len()];
            m.unpack(f.payload(), v).unwrap();
            assert_eq!(
                sign_extend(v[v.len() - 1], 16) as i16,
                torques[usize::from(k) - 1],
                "node {k}"
            );
        }
        assert_eq!(
            TorqueGroup::of(NodeId::new(5).unwrap()),
            TorqueGroup {
                cob_id: 0x205,
                slot: 0
            }
        );
        assert!(TorqueGroup::encode(0x201, &[0; 5]).is_none());
    }
}
