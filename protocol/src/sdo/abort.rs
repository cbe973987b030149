//! SDO abort codes (CiA 301 §7.2.4.3.17), sent as `u32` little-endian in bytes 4..8 of an abort frame.

macro_rules! abort_codes {
    ($( $(#[$m:meta])* $name:ident = $val:expr, )*) => {
        /// Why an SDO transfer was aborted. Codes this crate does not know are kept as `Unknown`.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        #[cfg_attr(feature = "defmt", derive(defmt::Format))]
        pub enum AbortCode {
            $( $(#[$m])* $name, )*
            /// Any other code, kept verbatim.
            Unknown(u32),
        }

        impl AbortCode {
            /// Every named code, in the order of CiA 301 table 22.
            pub const ALL: &'static [AbortCode] = &[ $( AbortCode::$name, )* ];

            /// The wire value.
            pub const fn code(self) -> u32 {
                match self {
                    $( AbortCode::$name => $val, )*
                    AbortCode::Unknown(v) => v,
                }
            }

            /// The enum for a wire value (`Unknown` for unnamed codes).
            pub const fn from_code(v: u32) -> Self {
                match v {
                    $( $val => AbortCode::$name, )*
                    other => AbortCode::Unknown(other),
                }
            }
        }
    };
}

abort_codes! {
    /// 0x0503_0000 toggle bit not alternated.
    ToggleNotAlternated = 0x0503_0000,
    /// 0x0504_0000 SDO protocol timed out.
    Timeout = 0x0504_0000,
    /// 0x0504_0001 client/server command specifier not valid or unknown.
    InvalidCommand = 0x0504_0001,
    /// 0x0504_0002 invalid block size (block mode only).
    InvalidBlockSize = 0x0504_0002,
    /// 0x0504_0003 invalid sequence number (block mode only).
    InvalidSequence = 0x0504_0003,
    /// 0x0504_0004 CRC error (block mode only).
    CrcError = 0x0504_0004,
    /// 0x0504_0005 out of memory.
    OutOfMemory = 0x0504_0005,
    /// 0x0601_0000 unsupported access to an object.
    UnsupportedAccess = 0x0601_0000,
    /// 0x0601_0001 attempt to read a write-only object.
    WriteOnly = 0x0601_0001,
    /// 0x0601_0002 attempt to write a read-only object.
    ReadOnly = 0x0601_0002,
    /// 0x0602_0000 object does not exist in the object dictionary.
    NoObject = 0x0602_0000,
    /// 0x0604_0041 object cannot be mapped to the PDO.
    NotMappable = 0x0604_0041,
    /// 0x0604_0042 number and length of mapped objects would exceed the PDO length.
    PdoLengthExceeded = 0x0604_0042,
    /// 0x0604_0043 general parameter incompatibility.
    ParameterIncompatible = 0x0604_0043,
    /// 0x0604_0047 general internal incompatibility in the device.
    InternalIncompatible = 0x0604_0047,
    /// 0x0606_0000 access failed due to a hardware error.
    HardwareError = 0x0606_0000,
    /// 0x0607_0010 data type does not match, length of service parameter does not match.
    LengthMismatch = 0x0607_0010,
    /// 0x0607_0012 data type does not match, length of service parameter too high.
    LengthTooHigh = 0x0607_0012,
    /// 0x0607_0013 data type does not match, length of service parameter too low.
    LengthTooLow = 0x0607_0013,
    /// 0x0609_0011 sub-index does not exist.
    NoSubIndex = 0x0609_0011,
    /// 0x0609_0030 invalid value for parameter (download only).
    InvalidValue = 0x0609_0030,
    /// 0x0609_0031 value of parameter written too high.
    ValueTooHigh = 0x0609_0031,
    /// 0x0609_0032 value of parameter written too low.
    ValueTooLow = 0x0609_0032,
    /// 0x0609_0036 maximum value is less than minimum value.
    MaxLessThanMin = 0x0609_0036,
    /// 0x060A_0023 resource not available: SDO connection.
    ResourceNotAvailable = 0x060A_0023,
    /// 0x0800_0000 general error.
    General = 0x0800_0000,
    /// 0x0800_0020 data cannot be transferred or stored to the application.
    CannotStore = 0x0800_0020,
    /// 0x0800_0021 … because of local control.
    CannotStoreLocalControl = 0x0800_0021,
    /// 0x0800_0022 … because of the present device state.
    CannotStoreDeviceState = 0x0800_0022,
    /// 0x0800_0023 object dictionary dynamic generation failed or no object dictionary present.
    NoObjectDictionary = 0x0800_0023,
    /// 0x0800_0024 no data available.
    NoData = 0x0800_0024,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_roundtrip_and_unknown_kept() {
        for &c in AbortCode::ALL {
            assert_eq!(AbortCode::from_code(c.code()), c);
        }
        assert_eq!(AbortCode::ALL.len(), 31);
        assert_eq!(AbortCode::from_code(0x0504_0004), AbortCode::CrcError);
        assert_eq!(AbortCode::Timeout.code(), 0x0504_0000);
        assert_eq!(
            AbortCode::from_code(0x1234_5678),
            AbortCode::Unknown(0x1234_5678)
        );
    }
}
