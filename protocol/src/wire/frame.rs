//! A classic CAN 2.0 frame (11- or 29-bit identifier, 0..=8 data bytes, data or remote).

use embedded_can::{Frame, Id, StandardId};

/// A classic CAN frame. `Copy`, fixed size (no heap), comparable byte for byte.
///
/// Invariant: `len <= 8`; bytes past `len` are zero (so `==` compares only meaningful data).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: Id,
    len: u8,
    data: [u8; 8],
    rtr: bool,
}

impl CanFrame {
    /// A data frame with an 11-bit identifier. `None` if `cob_id > 0x7FF` or `data.len() > 8`.
    pub fn new_standard(cob_id: u16, data: &[u8]) -> Option<Self> {
        let id = StandardId::new(cob_id)?;
        <Self as Frame>::new(id, data)
    }

    /// The 11-bit identifier (CANopen COB-ID), or `None` for an extended frame.
    pub fn cob_id(&self) -> Option<u16> {
        match self.id {
            Id::Standard(s) => Some(s.as_raw()),
            Id::Extended(_) => None,
        }
    }

    /// The raw identifier value (11 or 29 bits).
    pub fn raw_id(&self) -> u32 {
        match self.id {
            Id::Standard(s) => u32::from(s.as_raw()),
            Id::Extended(e) => e.as_raw(),
        }
    }

    /// The `len` bytes after the identifier: the data of a data frame; for a remote frame `len`
    /// (its DLC) zero bytes — [`Frame::data`] is empty for a remote frame.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// All eight data bytes, zero past `len`. Handy for fixed-layout protocols (SDO, LSS).
    pub fn data8(&self) -> &[u8; 8] {
        &self.data
    }
}

impl Frame for CanFrame {
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        if data.len() > 8 {
            return None;
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Some(CanFrame {
            id: id.into(),
            len: data.len() as u8,
            data: buf,
            rtr: false,
        })
    }

    fn new_remote(id: impl Into<Id>, dlc: usize) -> Option<Self> {
        if dlc > 8 {
            return None;
        }
        Some(CanFrame {
            id: id.into(),
            len: dlc as u8,
            data: [0; 8],
            rtr: true,
        })
    }

    fn is_extended(&self) -> bool {
        matches!(self.id, Id::Extended(_))
    }

    fn is_remote_frame(&self) -> bool {
        self.rtr
    }

    fn id(&self) -> Id {
        self.id
    }

    fn dlc(&self) -> usize {
        usize::from(self.len)
    }

    fn data(&self) -> &[u8] {
        if self.rtr { &[] } else { self.payload() }
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for CanFrame {
    fn format(&self, f: defmt::Formatter) {
        defmt::write!(f, "{=u32:03x}#{=[u8]:02x}", self.raw_id(), self.payload())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_frame_roundtrip() {
        let f = CanFrame::new_standard(0x605, &[0x40, 0x00, 0x20, 0x00]).unwrap();
        assert_eq!(f.cob_id(), Some(0x605));
        assert_eq!(f.dlc(), 4);
        assert_eq!(f.payload(), &[0x40, 0x00, 0x20, 0x00]);
        assert_eq!(f.data8(), &[0x40, 0, 0x20, 0, 0, 0, 0, 0]);
        assert!(CanFrame::new_standard(0x800, &[]).is_none());
        assert!(CanFrame::new_standard(0x100, &[0; 9]).is_none());
    }

    #[test]
    fn arbitration_order_follows_id() {
        let hi = CanFrame::new_standard(0x080, &[]).unwrap();
        let lo = CanFrame::new_standard(0x605, &[]).unwrap();
        assert!(hi.id() < lo.id(), "lower identifier wins arbitration");
    }
}
