//! EMCY (CiA 301 §7.2.7): `[error code u16 LE, error register (0x1001) u8, 5 manufacturer bytes]` on
//! COB-ID 0x080 + node. Error code 0x0000 signals "error reset / no error".

use crate::cob::{self, Cob, NodeId};
use crate::wire::CanFrame;

/// Standard error codes (CiA 301 table 21, CiA 402 additions) used by modrob modules.
pub mod code {
    /// Error reset or no error.
    pub const NO_ERROR: u16 = 0x0000;
    /// Generic error.
    pub const GENERIC: u16 = 0x1000;
    /// Current, device output side (e.g. motor over-current).
    pub const CURRENT_OUTPUT: u16 = 0x2300;
    /// Mains / DC-link over-voltage.
    pub const OVER_VOLTAGE: u16 = 0x3210;
    /// Mains / DC-link under-voltage.
    pub const UNDER_VOLTAGE: u16 = 0x3220;
    /// Excess ambient temperature.
    pub const TEMPERATURE_AMBIENT: u16 = 0x4110;
    /// Excess device temperature.
    pub const TEMPERATURE_DEVICE: u16 = 0x4210;
    /// Device hardware.
    pub const HARDWARE: u16 = 0x5000;
    /// Internal software.
    pub const SOFTWARE_INTERNAL: u16 = 0x6100;
    /// Data set (e.g. invalid parameter record).
    pub const DATA_SET: u16 = 0x6300;
    /// Sensor (encoder).
    pub const SENSOR: u16 = 0x7300;
    /// CAN overrun (objects lost).
    pub const CAN_OVERRUN: u16 = 0x8110;
    /// CAN in error passive mode.
    pub const CAN_PASSIVE: u16 = 0x8120;
    /// Life guard or heartbeat error.
    pub const HEARTBEAT: u16 = 0x8130;
    /// Recovered from bus off.
    pub const BUS_OFF_RECOVERED: u16 = 0x8140;
    /// PDO not processed due to length error.
    pub const PDO_LENGTH: u16 = 0x8210;
    /// Following error (CiA 402 position/velocity deviation).
    pub const FOLLOWING_ERROR: u16 = 0x8611;
    /// Device specific.
    pub const DEVICE_SPECIFIC: u16 = 0xFF00;
}

/// Error register bits (object 0x1001).
pub mod register {
    /// Generic error (set whenever any error is present).
    pub const GENERIC: u8 = 1 << 0;
    /// Current.
    pub const CURRENT: u8 = 1 << 1;
    /// Voltage.
    pub const VOLTAGE: u8 = 1 << 2;
    /// Temperature.
    pub const TEMPERATURE: u8 = 1 << 3;
    /// Communication error (overrun, error state).
    pub const COMMUNICATION: u8 = 1 << 4;
    /// Device-profile specific.
    pub const PROFILE: u8 = 1 << 5;
    /// Manufacturer specific.
    pub const MANUFACTURER: u8 = 1 << 7;
}

/// One emergency message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Emcy {
    /// Emergency error code.
    pub error_code: u16,
    /// Error register (0x1001) at the time of the error.
    pub error_register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
}

impl Emcy {
    /// Decode an EMCY frame: `Some((node, emcy))` for an 8-byte frame on 0x081..=0x0FF.
    pub fn parse(frame: &CanFrame) -> Option<(NodeId, Emcy)> {
        let Some(Cob::Emcy(node)) = frame.cob_id().map(Cob::classify) else {
            return None;
        };
        let b: &[u8; 8] = frame.payload().try_into().ok()?;
        Some((
            node,
            Emcy {
                error_code: u16::from_le_bytes([b[0], b[1]]),
                error_register: b[2],
                vendor: [b[3], b[4], b[5], b[6], b[7]],
            },
        ))
    }

    /// Encode for `node`.
    pub fn to_frame(&self, node: NodeId) -> Option<CanFrame> {
        let mut b = [0u8; 8];
        b[..2].copy_from_slice(&self.error_code.to_le_bytes());
        b[2] = self.error_register;
        b[3..].copy_from_slice(&self.vendor);
        CanFrame::new_standard(cob::emcy(node), &b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout() {
        let n = NodeId::new(4).unwrap();
        let e = Emcy {
            error_code: code::HEARTBEAT,
            error_register: register::GENERIC | register::COMMUNICATION,
            vendor: [1, 2, 3, 4, 5],
        };
        let f = e.to_frame(n).unwrap();
        assert_eq!(f.cob_id(), Some(0x084));
        assert_eq!(f.payload(), &[0x30, 0x81, 0x11, 1, 2, 3, 4, 5]);
        assert_eq!(Emcy::parse(&f), Some((n, e)));
        assert_eq!(
            Emcy::parse(&CanFrame::new_standard(0x080, &[0; 8]).unwrap()),
            None,
            "SYNC"
        );
    }
}
