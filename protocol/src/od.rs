//! The object dictionary as an SDO server sees it, and the static description EDS files are made from.
//!
//! The server never owns data: it calls [`ObjectDictionary`] with (index, sub-index, byte offset).
//! Downloads are staged: [`ObjectDictionary::begin_write`], then [`ObjectDictionary::write`] chunks in
//! order with `last = true` on the final one — the dictionary validates the *whole* value there and
//! commits it or returns an abort code (nothing half-applied). A transfer that dies midway ends with
//! [`ObjectDictionary::abort_write`], which must discard the staged bytes. This lets a DOMAIN of any size
//! (the module record, ≥ 1 KiB) be streamed into a staging buffer and checked before it replaces the
//! stored one.

pub use crate::sdo::AbortCode;

/// What an SDO server needs from the device's data.
pub trait ObjectDictionary {
    /// Current size in bytes of the value at (`index`, `sub`) for an upload.
    /// Errors: [`AbortCode::NoObject`], [`AbortCode::NoSubIndex`], [`AbortCode::WriteOnly`], …
    fn size(&self, index: u16, sub: u8) -> Result<usize, AbortCode>;

    /// Copy up to `buf.len()` bytes of the value starting at byte `offset` into `buf`; returns how many
    /// were copied (less than `buf.len()` only at the end of the value). Must be repeatable: block upload
    /// re-reads a range after a lost segment.
    fn read(
        &mut self,
        index: u16,
        sub: u8,
        offset: usize,
        buf: &mut [u8],
    ) -> Result<usize, AbortCode>;

    /// A download to (`index`, `sub`) starts; `size` is the total the client announced, if any. Reject
    /// early here (read-only, no object, too long → [`AbortCode::LengthTooHigh`] / [`AbortCode::OutOfMemory`]).
    fn begin_write(&mut self, index: u16, sub: u8, size: Option<usize>) -> Result<(), AbortCode> {
        let _ = (index, sub, size);
        Ok(())
    }

    /// Stage `data` at byte `offset` (chunks arrive in order, `offset` = bytes staged so far). With
    /// `last = true` the value is complete: validate all of it and commit, or return an abort code and
    /// keep the old value.
    fn write(
        &mut self,
        index: u16,
        sub: u8,
        offset: usize,
        data: &[u8],
        last: bool,
    ) -> Result<(), AbortCode>;

    /// The running download was aborted (by either side or a timeout): drop the staged bytes.
    fn abort_write(&mut self, index: u16, sub: u8) {
        let _ = (index, sub);
    }
}

/// CiA 301 data types (the EDS `DataType` code is the discriminant).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u16)]
pub enum DataType {
    /// BOOLEAN.
    Boolean = 0x0001,
    /// INTEGER8.
    I8 = 0x0002,
    /// INTEGER16.
    I16 = 0x0003,
    /// INTEGER32.
    I32 = 0x0004,
    /// UNSIGNED8.
    U8 = 0x0005,
    /// UNSIGNED16.
    U16 = 0x0006,
    /// UNSIGNED32.
    U32 = 0x0007,
    /// REAL32.
    F32 = 0x0008,
    /// VISIBLE_STRING.
    VisibleString = 0x0009,
    /// OCTET_STRING.
    OctetString = 0x000A,
    /// UNICODE_STRING.
    UnicodeString = 0x000B,
    /// DOMAIN (opaque bytes of any length).
    Domain = 0x000F,
    /// REAL64.
    F64 = 0x0011,
    /// INTEGER64.
    I64 = 0x0015,
    /// UNSIGNED64.
    U64 = 0x001B,
}

impl DataType {
    /// The EDS/CiA 301 code.
    pub const fn code(self) -> u16 {
        self as u16
    }

    /// Fixed size in bytes, `None` for strings and DOMAIN.
    pub const fn size(self) -> Option<usize> {
        Some(match self {
            DataType::Boolean | DataType::I8 | DataType::U8 => 1,
            DataType::I16 | DataType::U16 => 2,
            DataType::I32 | DataType::U32 | DataType::F32 => 4,
            DataType::F64 | DataType::I64 | DataType::U64 => 8,
            _ => return None,
        })
    }
}

/// SDO access rights (EDS `AccessType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Access {
    /// Read only (may change at run time).
    Ro,
    /// Write only.
    Wo,
    /// Read and write.
    Rw,
    /// Constant.
    Const,
}

impl Access {
    /// The EDS keyword.
    pub const fn eds(self) -> &'static str {
        match self {
            Access::Ro => "ro",
            Access::Wo => "wo",
            Access::Rw => "rw",
            Access::Const => "const",
        }
    }
    /// May an SDO client read it?
    pub const fn readable(self) -> bool {
        !matches!(self, Access::Wo)
    }
    /// May an SDO client write it?
    pub const fn writable(self) -> bool {
        matches!(self, Access::Wo | Access::Rw)
    }
}

/// The default value of an entry as written in an EDS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DefaultValue {
    /// No default (DOMAIN, or filled at run time).
    None,
    /// An unsigned integer.
    Unsigned(u64),
    /// A signed integer.
    Signed(i64),
    /// A real number.
    Real(f64),
    /// `$NODEID+offset` (COB-IDs that depend on the node-ID).
    NodeIdPlus(u32),
    /// A visible string.
    Str(&'static str),
}

/// Static description of one (index, sub-index) entry; a device's dictionary is a `&'static [ObjectInfo]`
/// sorted by (index, sub). Entries sharing an index with sub > 0 form a RECORD in the EDS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectInfo {
    /// Object index.
    pub index: u16,
    /// Sub-index (0 for a plain VAR).
    pub sub: u8,
    /// Parameter name (EDS `ParameterName`).
    pub name: &'static str,
    /// Data type.
    pub data_type: DataType,
    /// Access rights.
    pub access: Access,
    /// May it be mapped into a PDO?
    pub pdo_mappable: bool,
    /// EDS default value.
    pub default: DefaultValue,
}

/// Look up (index, sub) in a description table (linear; tables are small).
pub fn find(objects: &[ObjectInfo], index: u16, sub: u8) -> Result<&ObjectInfo, AbortCode> {
    let mut index_seen = false;
    for o in objects {
        if o.index == index {
            index_seen = true;
            if o.sub == sub {
                return Ok(o);
            }
        }
    }
    Err(if index_seen {
        AbortCode::NoSubIndex
    } else {
        AbortCode::NoObject
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: &[ObjectInfo] = &[
        ObjectInfo {
            index: 0x1000,
            sub: 0,
            name: "Device type",
            data_type: DataType::U32,
            access: Access::Ro,
            pdo_mappable: false,
            default: DefaultValue::Unsigned(0),
        },
        ObjectInfo {
            index: 0x1018,
            sub: 1,
            name: "Vendor-ID",
            data_type: DataType::U32,
            access: Access::Ro,
            pdo_mappable: false,
            default: DefaultValue::None,
        },
    ];

    #[test]
    fn find_distinguishes_missing_index_and_sub() {
        assert_eq!(find(T, 0x1018, 1).map(|o| o.name), Ok("Vendor-ID"));
        assert_eq!(find(T, 0x1018, 2).err(), Some(AbortCode::NoSubIndex));
        assert_eq!(find(T, 0x2000, 0).err(), Some(AbortCode::NoObject));
        assert_eq!(DataType::Domain.code(), 0x000F);
        assert_eq!(DataType::I16.size(), Some(2));
        assert!(Access::Rw.writable() && !Access::Ro.writable() && !Access::Wo.readable());
    }
}
