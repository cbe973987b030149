//! LSS frame layouts (CiA 305): 8 bytes on 0x7E5 (master → slave) and 0x7E4 (slave → master), byte 0
//! the command specifier.

/// The LSS address: object 0x1018 sub 1..=4.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LssAddress {
    /// Vendor-ID (0x1018:1).
    pub vendor: u32,
    /// Product code (0x1018:2).
    pub product: u32,
    /// Revision number (0x1018:3).
    pub revision: u32,
    /// Serial number (0x1018:4).
    pub serial: u32,
}

impl LssAddress {
    /// Part `i` (0 vendor, 1 product, 2 revision, 3 serial) — the Fastscan `LSSSub` numbering.
    pub const fn part(&self, i: u8) -> Option<u32> {
        match i {
            0 => Some(self.vendor),
            1 => Some(self.product),
            2 => Some(self.revision),
            3 => Some(self.serial),
            _ => None,
        }
    }
    /// From the four parts in Fastscan order.
    pub const fn from_parts(p: [u32; 4]) -> Self {
        LssAddress {
            vendor: p[0],
            product: p[1],
            revision: p[2],
            serial: p[3],
        }
    }
}

impl From<crate::record::Identity> for LssAddress {
    /// A module's LSS address is its identity object 0x1018.
    fn from(i: crate::record::Identity) -> Self {
        LssAddress::from_parts([i.vendor_id, i.product_code, i.revision, i.serial])
    }
}

/// Master → slave requests.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LssRequest {
    /// 0x04: switch all slaves to waiting (`false`) or configuration (`true`).
    SwitchGlobal { configuration: bool },
    /// 0x40..=0x43: switch state selective, part 0..=3 of the address (slave answers 0x44 after part 3).
    SwitchSelective { part: u8, value: u32 },
    /// 0x11: configure node-ID (1..=127, or 0xFF = unconfigured).
    ConfigureNodeId { node_id: u8 },
    /// 0x13: configure bit timing (table selector, table index).
    ConfigureBitTiming { table: u8, index: u8 },
    /// 0x15: activate bit timing after `delay_ms` (twice: before and after switching).
    ActivateBitTiming { delay_ms: u16 },
    /// 0x17: store configuration (node-ID, bit timing) in non-volatile memory.
    StoreConfiguration,
    /// 0x46..=0x4B: identify remote slave — vendor, product, revision low/high, serial low/high.
    IdentifyRemote { step: u8, value: u32 },
    /// 0x4C: identify non-configured remote slaves.
    IdentifyNonConfigured,
    /// 0x51: Fastscan.
    Fastscan {
        id_number: u32,
        bit_checked: u8,
        sub: u8,
        next: u8,
    },
    /// 0x5A..=0x5D inquire vendor/product/revision/serial (part 0..=3), 0x5E node-ID (part 4).
    Inquire { part: u8 },
    /// Anything else, kept.
    Unknown([u8; 8]),
}

/// Slave → master responses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LssResponse {
    /// 0x44: selective switch matched; slave is in configuration state.
    SwitchSelective,
    /// 0x11 / 0x13 / 0x17 confirmation: `cs`, error code (0 = ok), spec error.
    Confirm { cs: u8, error: u8, spec: u8 },
    /// 0x4F: identify slave (answer to identify remote slave and Fastscan).
    IdentifySlave,
    /// 0x50: identify non-configured slave.
    IdentifyNonConfigured,
    /// 0x5A..=0x5D: address part 0..=3; 0x5E: node-ID (part 4) in the low byte.
    Inquire { part: u8, value: u32 },
    /// Anything else, kept.
    Unknown([u8; 8]),
}

fn u32_at1(b: &[u8; 8]) -> u32 {
    u32::from_le_bytes([b[1], b[2], b[3], b[4]])
}

fn pad(bytes: &[u8]) -> [u8; 8] {
    let mut b = [0u8; 8];
    let n = bytes.len().min(8);
    b[..n].copy_from_slice(&bytes[..n]);
    b
}

impl LssRequest {
    /// Decode (short frames read as zero-padded; empty is `Unknown`).
    pub fn parse(bytes: &[u8]) -> Self {
        let b = pad(bytes);
        if bytes.is_empty() {
            return LssRequest::Unknown(b);
        }
        match b[0] {
            0x04 if b[1] <= 1 => LssRequest::SwitchGlobal {
                configuration: b[1] == 1,
            },
            0x40..=0x43 => LssRequest::SwitchSelective {
                part: b[0] - 0x40,
                value: u32_at1(&b),
            },
            0x11 => LssRequest::ConfigureNodeId { node_id: b[1] },
            0x13 => LssRequest::ConfigureBitTiming {
                table: b[1],
                index: b[2],
            },
            0x15 => LssRequest::ActivateBitTiming {
                delay_ms: u16::from_le_bytes([b[1], b[2]]),
            },
            0x17 => LssRequest::StoreConfiguration,
            0x46..=0x4B => LssRequest::IdentifyRemote {
                step: b[0] - 0x46,
                value: u32_at1(&b),
            },
            0x4C => LssRequest::IdentifyNonConfigured,
            0x51 => LssRequest::Fastscan {
                id_number: u32_at1(&b),
                bit_checked: b[5],
                sub: b[6],
                next: b[7],
            },
            0x5A..=0x5E => LssRequest::Inquire { part: b[0] - 0x5A },
            _ => LssRequest::Unknown(b),
        }
    }

    /// Encode into 8 bytes.
    pub fn emit(&self, out: &mut [u8; 8]) {
        *out = [0; 8];
        match *self {
            LssRequest::SwitchGlobal { configuration } => {
                out[0] = 0x04;
                out[1] = u8::from(configuration);
            }
            LssRequest::SwitchSelective { part, value } => {
                out[0] = 0x40 + part.min(3);
                out[1..5].copy_from_slice(&value.to_le_bytes());
            }
            LssRequest::ConfigureNodeId { node_id } => {
                out[0] = 0x11;
                out[1] = node_id;
            }
            LssRequest::ConfigureBitTiming { table, index } => {
                out[0] = 0x13;
                out[1] = table;
                out[2] = index;
            }
            LssRequest::ActivateBitTiming { delay_ms } => {
                out[0] = 0x15;
                out[1..3].copy_from_slice(&delay_ms.to_le_bytes());
            }
            LssRequest::StoreConfiguration => out[0] = 0x17,
            LssRequest::IdentifyRemote { step, value } => {
                out[0] = 0x46 + step.min(5);
                out[1..5].copy_from_slice(&value.to_le_bytes());
            }
            LssRequest::IdentifyNonConfigured => out[0] = 0x4C,
            LssRequest::Fastscan {
                id_number,
                bit_checked,
                sub,
                next,
            } => {
                out[0] = 0x51;
                out[1..5].copy_from_slice(&id_number.to_le_bytes());
                out[5] = bit_checked;
                out[6] = sub;
                out[7] = next;
            }
            LssRequest::Inquire { part } => out[0] = 0x5A + part.min(4),
            LssRequest::Unknown(b) => *out = b,
        }
    }
}

impl LssResponse {
    /// Decode.
    pub fn parse(bytes: &[u8]) -> Self {
        let b = pad(bytes);
        if bytes.is_empty() {
            return LssResponse::Unknown(b);
        }
        match b[0] {
            0x44 => LssResponse::SwitchSelective,
            cs @ (0x11 | 0x13 | 0x17) => LssResponse::Confirm {
                cs,
                error: b[1],
                spec: b[2],
            },
            0x4F => LssResponse::IdentifySlave,
            0x50 => LssResponse::IdentifyNonConfigured,
            0x5A..=0x5D => LssResponse::Inquire {
                part: b[0] - 0x5A,
                value: u32_at1(&b),
            },
            0x5E => LssResponse::Inquire {
                part: 4,
                value: u32::from(b[1]),
            },
            _ => LssResponse::Unknown(b),
        }
    }

    /// Encode into 8 bytes.
    pub fn emit(&self, out: &mut [u8; 8]) {
        *out = [0; 8];
        match *self {
            LssResponse::SwitchSelective => out[0] = 0x44,
            LssResponse::Confirm { cs, error, spec } => {
                out[0] = cs;
                out[1] = error;
                out[2] = spec;
            }
            LssResponse::IdentifySlave => out[0] = 0x4F,
            LssResponse::IdentifyNonConfigured => out[0] = 0x50,
            LssResponse::Inquire { part: 4, value } => {
                out[0] = 0x5E;
                out[1] = value as u8;
            }
            LssResponse::Inquire { part, value } => {
                out[0] = 0x5A + part.min(3);
                out[1..5].copy_from_slice(&value.to_le_bytes());
            }
            LssResponse::Unknown(b) => *out = b,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_answer_frames() {
        let mut b = [0u8; 8];
        let cases: [(LssRequest, [u8; 8]); 8] = [
            (
                LssRequest::SwitchGlobal {
                    configuration: true,
                },
                [0x04, 1, 0, 0, 0, 0, 0, 0],
            ),
            (
                LssRequest::SwitchSelective {
                    part: 3,
                    value: 0x0102_0304,
                },
                [0x43, 4, 3, 2, 1, 0, 0, 0],
            ),
            (
                LssRequest::ConfigureNodeId { node_id: 5 },
                [0x11, 5, 0, 0, 0, 0, 0, 0],
            ),
            (
                LssRequest::ConfigureBitTiming { table: 0, index: 0 },
                [0x13, 0, 0, 0, 0, 0, 0, 0],
            ),
            (
                LssRequest::ActivateBitTiming { delay_ms: 0x0102 },
                [0x15, 2, 1, 0, 0, 0, 0, 0],
            ),
            (
                LssRequest::IdentifyNonConfigured,
                [0x4C, 0, 0, 0, 0, 0, 0, 0],
            ),
            (
                LssRequest::Fastscan {
                    id_number: 0x1234_5678,
                    bit_checked: 0x80,
                    sub: 0,
                    next: 0,
                },
                [0x51, 0x78, 0x56, 0x34, 0x12, 0x80, 0, 0],
            ),
            (LssRequest::Inquire { part: 4 }, [0x5E, 0, 0, 0, 0, 0, 0, 0]),
        ];
        for (r, want) in cases {
            r.emit(&mut b);
            assert_eq!(b, want, "{r:?}");
            assert_eq!(LssRequest::parse(&b), r);
        }
        for (r, want) in [
            (LssResponse::IdentifySlave, [0x4F, 0, 0, 0, 0, 0, 0, 0]),
            (
                LssResponse::Confirm {
                    cs: 0x11,
                    error: 0,
                    spec: 0,
                },
                [0x11, 0, 0, 0, 0, 0, 0, 0],
            ),
            (
                LssResponse::Inquire { part: 4, value: 7 },
                [0x5E, 7, 0, 0, 0, 0, 0, 0],
            ),
            (
                LssResponse::Inquire {
                    part: 1,
                    value: 0xAABB_CCDD,
                },
                [0x5B, 0xDD, 0xCC, 0xBB, 0xAA, 0, 0, 0],
            ),
        ] {
            r.emit(&mut b);
            assert_eq!(b, want, "{r:?}");
            assert_eq!(LssResponse::parse(&b), r);
        }
        assert!(matches!(
            LssRequest::parse(&[0x04, 2]),
            LssRequest::Unknown(_)
        ));
    }
}
