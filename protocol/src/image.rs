//! The firmware update image format (CiA 302-3 program download, modrob's container): what
//! `modrob firmware pack` writes, what 0x1F50 streams into a module's dfu slot, and what the
//! bootloader checks before it starts a program — the one definition, shared by the firmware
//! (`firmware::update` re-exports it), the host's update client and the simulator.
//!
//! An image is `[64-byte header][0xFF up to IMAGE_OFFSET][program]`. The header (little endian):
//! bytes 0..4 magic "MRFW", 4..6 format version, 6..8 header length, 8..12 vendor-ID (0x1018:1),
//! 12..16 product code (0x1018:2), 16..20 software identification (0x1F56:1), 20..24 program
//! length, 24..28 program CRC-32, 28..60 reserved (0), 60..64 CRC-32 of bytes 0..60.

use crc::{CRC_32_ISO_HDLC, Crc};

const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Header magic, "MRFW" (modrob firmware) in little-endian byte order.
pub const IMAGE_MAGIC: u32 = u32::from_le_bytes(*b"MRFW");
/// Image format version of this firmware.
pub const IMAGE_FORMAT: u16 = 1;
/// Bytes of the header.
pub const HEADER_LEN: usize = 64;
/// Offset of the program in a slot and in an update file (the Cortex-M4 vector table of the
/// STM32G474, 118 vectors, needs a 512-byte aligned address).
pub const IMAGE_OFFSET: u32 = 0x200;

/// CRC-32 (ISO-HDLC, as zlib and `protocol::record`) of `data`.
pub fn crc32(data: &[u8]) -> u32 {
    CRC32.checksum(data)
}

/// The header of an update image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ImageHeader {
    /// Vendor-ID the image was built for (0x1018:1).
    pub vendor_id: u32,
    /// Product code the image was built for (0x1018:2).
    pub product_code: u32,
    /// Software identification, served at 0x1F56:1 (modrob packs `major << 24 | minor << 16 | patch`).
    pub software_id: u32,
    /// Program length, bytes (after [`IMAGE_OFFSET`]).
    pub length: u32,
    /// CRC-32 of the program.
    pub crc: u32,
}

/// Why bytes are not a valid image header or slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ImageError {
    /// Header area erased: no image.
    Blank,
    /// Bytes 0..4 are not [`IMAGE_MAGIC`].
    BadMagic { found: u32 },
    /// Header CRC (bytes 60..64) does not match bytes 0..60.
    HeaderCrc { stored: u32, computed: u32 },
    /// Format version other than [`IMAGE_FORMAT`].
    Format { found: u16 },
    /// Program longer than the slot holds.
    TooLong { length: u32, capacity: u32 },
    /// The program's CRC-32 (read back) differs from the header's.
    ProgramCrc { stored: u32, computed: u32 },
}

impl core::fmt::Display for ImageError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ImageError::Blank => write!(f, "no image (header erased)"),
            ImageError::BadMagic { found } => {
                write!(
                    f,
                    "bytes 0..4: magic {found:#010x}, expected {IMAGE_MAGIC:#010x} (\"MRFW\")"
                )
            }
            ImageError::HeaderCrc { stored, computed } => write!(
                f,
                "bytes 60..64: header CRC {stored:#010x}, computed {computed:#010x}"
            ),
            ImageError::Format { found } => {
                write!(
                    f,
                    "bytes 4..6: format {found}, this firmware reads {IMAGE_FORMAT}"
                )
            }
            ImageError::TooLong { length, capacity } => write!(
                f,
                "bytes 20..24: program of {length} bytes, the slot holds {capacity}"
            ),
            ImageError::ProgramCrc { stored, computed } => write!(
                f,
                "program CRC-32 {computed:#010x}, header says {stored:#010x}"
            ),
        }
    }
}

impl ImageHeader {
    /// The header of `program` for this vendor, product and software id.
    pub fn for_program(
        vendor_id: u32,
        product_code: u32,
        software_id: u32,
        program: &[u8],
    ) -> Self {
        ImageHeader {
            vendor_id,
            product_code,
            software_id,
            length: program.len() as u32,
            crc: crc32(program),
        }
    }

    /// Total bytes of a slot image / update file with this header.
    pub fn image_len(&self) -> u64 {
        u64::from(IMAGE_OFFSET) + u64::from(self.length)
    }

    /// The 64 header bytes.
    pub fn to_bytes(&self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0..4].copy_from_slice(&IMAGE_MAGIC.to_le_bytes());
        b[4..6].copy_from_slice(&IMAGE_FORMAT.to_le_bytes());
        b[6..8].copy_from_slice(&(HEADER_LEN as u16).to_le_bytes());
        b[8..12].copy_from_slice(&self.vendor_id.to_le_bytes());
        b[12..16].copy_from_slice(&self.product_code.to_le_bytes());
        b[16..20].copy_from_slice(&self.software_id.to_le_bytes());
        b[20..24].copy_from_slice(&self.length.to_le_bytes());
        b[24..28].copy_from_slice(&self.crc.to_le_bytes());
        let c = crc32(&b[..60]);
        b[60..64].copy_from_slice(&c.to_le_bytes());
        b
    }

    /// Parses and checks a header (magic, header CRC, format); `capacity` is the largest
    /// program the slot holds.
    pub fn parse(b: &[u8; HEADER_LEN], capacity: u32) -> Result<Self, ImageError> {
        if b.iter().all(|&x| x == 0xFF) {
            return Err(ImageError::Blank);
        }
        let w = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        if w(0) != IMAGE_MAGIC {
            return Err(ImageError::BadMagic { found: w(0) });
        }
        let computed = crc32(&b[..60]);
        if w(60) != computed {
            return Err(ImageError::HeaderCrc {
                stored: w(60),
                computed,
            });
        }
        let format = u16::from_le_bytes([b[4], b[5]]);
        if format != IMAGE_FORMAT {
            return Err(ImageError::Format { found: format });
        }
        let h = ImageHeader {
            vendor_id: w(8),
            product_code: w(12),
            software_id: w(16),
            length: w(20),
            crc: w(24),
        };
        if h.length > capacity {
            return Err(ImageError::TooLong {
                length: h.length,
                capacity,
            });
        }
        Ok(h)
    }
}
