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
    /// Communication, generic (modrob: left operational while the drive was enabled).
    pub const COMMUNICATION: u16 = 0x8100;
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
    /// RPDO timeout (CiA 301 0x8250; modrob: no torque command within the command deadline).
    pub const RPDO_TIMEOUT: u16 = 0x8250;
    /// Following error (CiA 402 position/velocity deviation).
    pub const FOLLOWING_ERROR: u16 = 0x8611;
    /// Reference limit (CiA 402 positioning controller): a joint beyond its record's position
    /// limit plus the firmware's margin. Manufacturer bytes: [`JointLimit::to_vendor`].
    pub const POSITION_LIMIT: u16 = 0x8612;
    /// Velocity speed controller (CiA 402): a joint faster than its record's velocity limit
    /// plus the firmware's margin. Manufacturer bytes: [`JointLimit::to_vendor`].
    pub const VELOCITY_LIMIT: u16 = 0x8400;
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

/// Which limit of a joint record was exceeded: named by the manufacturer bytes of the limit
/// EMCYs ([`code::POSITION_LIMIT`], [`code::VELOCITY_LIMIT`]) and by the host's limit events.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum JointLimit {
    /// `q > upper_limit`.
    PositionUpper,
    /// `q < lower_limit`.
    PositionLower,
    /// `q̇ > velocity_limit`.
    VelocityPositive,
    /// `q̇ < −velocity_limit`.
    VelocityNegative,
}

impl JointLimit {
    /// Manufacturer byte 0 of the limit EMCYs.
    pub fn code(self) -> u8 {
        match self {
            JointLimit::PositionUpper => 1,
            JointLimit::PositionLower => 2,
            JointLimit::VelocityPositive => 3,
            JointLimit::VelocityNegative => 4,
        }
    }

    /// From manufacturer byte 0.
    pub fn from_code(c: u8) -> Option<JointLimit> {
        match c {
            1 => Some(JointLimit::PositionUpper),
            2 => Some(JointLimit::PositionLower),
            3 => Some(JointLimit::VelocityPositive),
            4 => Some(JointLimit::VelocityNegative),
            _ => None,
        }
    }

    /// The EMCY error code of this limit.
    pub fn emcy_code(self) -> u16 {
        if self.is_position() {
            code::POSITION_LIMIT
        } else {
            code::VELOCITY_LIMIT
        }
    }

    /// Position (rad or m) rather than velocity (rad/s or m/s).
    pub fn is_position(self) -> bool {
        matches!(self, JointLimit::PositionUpper | JointLimit::PositionLower)
    }

    /// Outward direction of the limit: +1 for the upper / positive ones, −1 otherwise.
    pub fn sign(self) -> f32 {
        match self {
            JointLimit::PositionUpper | JointLimit::VelocityPositive => 1.0,
            JointLimit::PositionLower | JointLimit::VelocityNegative => -1.0,
        }
    }

    /// Name as printed (`"upper_limit"`, `"lower_limit"`, `"velocity_limit"`, `"-velocity_limit"`:
    /// the record's field names).
    pub fn name(self) -> &'static str {
        match self {
            JointLimit::PositionUpper => "upper_limit",
            JointLimit::PositionLower => "lower_limit",
            JointLimit::VelocityPositive => "velocity_limit",
            JointLimit::VelocityNegative => "-velocity_limit",
        }
    }

    /// Manufacturer bytes of a limit EMCY: `[code, measured value as f32 LE]` (rad, m, rad/s or
    /// m/s, the raw joint coordinate without δ^J).
    pub fn to_vendor(self, measured: f32) -> [u8; 5] {
        let v = measured.to_le_bytes();
        [self.code(), v[0], v[1], v[2], v[3]]
    }

    /// The limit and measured value of a limit EMCY's manufacturer bytes, if it is one.
    pub fn from_emcy(e: &Emcy) -> Option<(JointLimit, f32)> {
        let l = JointLimit::from_code(e.vendor[0])?;
        if l.emcy_code() != e.error_code {
            return None;
        }
        let v = f32::from_le_bytes([e.vendor[1], e.vendor[2], e.vendor[3], e.vendor[4]]);
        Some((l, v))
    }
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

    #[test]
    fn limit_emcy_names_the_limit_and_value() {
        let e = Emcy {
            error_code: 0x8612,
            error_register: register::GENERIC | register::PROFILE,
            vendor: JointLimit::PositionLower.to_vendor(-0.25),
        };
        assert_eq!(e.vendor[0], 2);
        assert_eq!(
            JointLimit::from_emcy(&e),
            Some((JointLimit::PositionLower, -0.25))
        );
        let v = Emcy {
            error_code: 0x8400,
            vendor: JointLimit::VelocityPositive.to_vendor(2.0),
            ..e
        };
        assert_eq!(
            JointLimit::from_emcy(&v),
            Some((JointLimit::VelocityPositive, 2.0))
        );
        // A velocity byte under the position code is not a limit EMCY.
        assert_eq!(
            JointLimit::from_emcy(&Emcy {
                error_code: 0x8612,
                ..v
            }),
            None
        );
        assert_eq!(JointLimit::from_code(0), None);
    }
}
