//! Flash images for provisioning a module on the bench: the record region image
//! (`modrob record image`) and the program image of a firmware ELF (`modrob firmware image`), as
//! raw binaries or Intel HEX.
//!
//! The record region image is not encoded here: the firmware's own
//! [`firmware::storage::RecordStore`] stores the record into an erased in-memory NOR flash of the
//! board's geometry ([`sim::flash::SimFlash`]: 2 KiB pages, 8-byte words, like the STM32G474) at
//! the board's layout ([`firmware::layout::BOARD_LAYOUT`]), and the image is that flash's record
//! region, both slots: what the module reads at boot after the image was flashed.

use std::fmt;

use firmware::layout::{
    BOARD_LAYOUT, FLASH_BASE, FLASH_PAGE, FLASH_SIZE, RECORD_LEN, RECORD_OFFSET, RECORD_START,
};
use firmware::storage::{RecordStore, StorageError};
use object::elf::{EM_ARM, PT_LOAD};
use object::read::elf::{ElfFile32, FileHeader, ProgramHeader};
use object::{Endianness, Object};

/// Image file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Intel HEX (I32HEX): data records at absolute addresses.
    Hex,
    /// Raw binary: the bytes from the image's base address on (the flasher needs that address).
    Bin,
}

/// A contiguous run of bytes at an absolute address.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Chunk {
    /// Absolute address of the first byte.
    pub address: u32,
    /// The bytes.
    pub data: Vec<u8>,
}

impl Chunk {
    /// One past the last byte's address.
    pub fn end(&self) -> u64 {
        u64::from(self.address) + self.data.len() as u64
    }
}

/// The record region image of an encoded record (`protocol::record::encode` output): the
/// [`RECORD_LEN`] bytes from [`RECORD_START`] on, slot 0 holding the record (sequence number 1),
/// slot 1 erased (0xFF), as the firmware's `RecordStore` leaves a blank region after one store.
pub fn record_region_image(record: &[u8]) -> Result<Chunk, StorageError> {
    let pages = (FLASH_SIZE / FLASH_PAGE) as usize;
    let mut flash = sim::flash::SimFlash::<8, 2048>::new(pages);
    let mut store = RecordStore::new(
        &mut flash,
        BOARD_LAYOUT.record_base,
        BOARD_LAYOUT.record_slot,
    )?;
    store.store(record)?;
    let start = RECORD_OFFSET as usize;
    let data = flash.bytes()[start..start + RECORD_LEN as usize].to_vec();
    Ok(Chunk {
        address: RECORD_START,
        data,
    })
}

/// Why an ELF has no program image.
#[derive(Debug, PartialEq, Eq)]
pub enum ElfImageError {
    /// Not a 32-bit ELF the `object` crate can read.
    Parse(object::read::Error),
    /// A loadable segment's file contents lie past the end of the file.
    SegmentPastEnd {
        /// Program header index.
        index: usize,
    },
    /// Not an ARM executable.
    Machine(u16),
    /// No loadable segment with file contents.
    Empty,
    /// A loadable segment outside the MCU's flash.
    OutsideFlash {
        /// Program header index.
        index: usize,
        /// Load (physical) address.
        address: u64,
        /// File size.
        len: u64,
    },
    /// A loadable segment over the record region: flashing it would destroy the record.
    OverRecord {
        /// Program header index.
        index: usize,
        /// Load (physical) address.
        address: u64,
        /// File size.
        len: u64,
    },
    /// Two loadable segments overlap.
    Overlap {
        /// Address where the later segment starts.
        address: u32,
    },
}

impl fmt::Display for ElfImageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let flash_end = u64::from(FLASH_BASE) + u64::from(FLASH_SIZE);
        match self {
            ElfImageError::Parse(e) => write!(f, "not a 32-bit ELF file: {e}"),
            ElfImageError::SegmentPastEnd { index } => write!(
                f,
                "not a 32-bit ELF file: segment {index} lies past the file end"
            ),
            ElfImageError::Machine(m) => write!(
                f,
                "ELF machine {m} is not ARM ({EM_ARM}): not a firmware for the STM32G474 \
                 (build it with --target thumbv7em-none-eabihf)"
            ),
            ElfImageError::Empty => write!(f, "the ELF has no loadable segment with contents"),
            ElfImageError::OutsideFlash {
                index,
                address,
                len,
            } => write!(
                f,
                "loadable segment {index} at {address:#010x} (+{len} bytes) lies outside the \
                 flash {FLASH_BASE:#010x}..{flash_end:#010x}"
            ),
            ElfImageError::OverRecord {
                index,
                address,
                len,
            } => write!(
                f,
                "loadable segment {index} at {address:#010x} (+{len} bytes) overlaps the record \
                 region {RECORD_START:#010x}..{:#010x}: flashing it would destroy the module's \
                 record",
                u64::from(RECORD_START) + u64::from(RECORD_LEN)
            ),
            ElfImageError::Overlap { address } => {
                write!(f, "two loadable segments overlap at {address:#010x}")
            }
        }
    }
}

impl std::error::Error for ElfImageError {}

/// The bytes an ELF puts into flash: every `PT_LOAD` segment with file contents, at its load
/// (physical) address — where `.data`'s initial values live, not its RAM address — sorted by
/// address. Each must lie in the flash and off the record region.
pub fn elf_flash_chunks(elf: &[u8]) -> Result<Vec<Chunk>, ElfImageError> {
    let file = ElfFile32::<Endianness>::parse(elf).map_err(ElfImageError::Parse)?;
    let endian = file.endian();
    let machine = file.elf_header().e_machine(endian);
    if machine != EM_ARM {
        return Err(ElfImageError::Machine(machine));
    }
    let flash_end = u64::from(FLASH_BASE) + u64::from(FLASH_SIZE);
    let record_end = u64::from(RECORD_START) + u64::from(RECORD_LEN);
    let mut chunks = Vec::new();
    for (index, ph) in file.elf_program_headers().iter().enumerate() {
        if ph.p_type(endian) != PT_LOAD || ph.p_filesz(endian) == 0 {
            continue;
        }
        let address = u64::from(ph.p_paddr(endian));
        let len = u64::from(ph.p_filesz(endian));
        if address < u64::from(FLASH_BASE) || address + len > flash_end {
            return Err(ElfImageError::OutsideFlash {
                index,
                address,
                len,
            });
        }
        if address < record_end && u64::from(RECORD_START) < address + len {
            return Err(ElfImageError::OverRecord {
                index,
                address,
                len,
            });
        }
        let data = ph
            .data(endian, elf)
            .map_err(|()| ElfImageError::SegmentPastEnd { index })?;
        chunks.push(Chunk {
            address: address as u32,
            data: data.to_vec(),
        });
    }
    if chunks.is_empty() {
        return Err(ElfImageError::Empty);
    }
    chunks.sort_by_key(|c| c.address);
    for w in chunks.windows(2) {
        if w[0].end() > u64::from(w[1].address) {
            return Err(ElfImageError::Overlap {
                address: w[1].address,
            });
        }
    }
    Ok(chunks)
}

/// The ELF's entry point (the reset handler's address), for the hex start record.
pub fn elf_entry(elf: &[u8]) -> Option<u32> {
    ElfFile32::<Endianness>::parse(elf)
        .ok()
        .map(|f| f.entry() as u32)
}

/// Raw binary of sorted, non-overlapping chunks: from the first chunk's address to the last
/// chunk's end, gaps filled with 0xFF (erased flash). Returns the base address and the bytes.
pub fn to_bin(chunks: &[Chunk]) -> (u32, Vec<u8>) {
    let Some(first) = chunks.first() else {
        return (0, Vec::new());
    };
    let base = first.address;
    let end = chunks.iter().map(Chunk::end).max().unwrap_or(first.end());
    let mut out = vec![0xFF; (end - u64::from(base)) as usize];
    for c in chunks {
        let off = (c.address - base) as usize;
        out[off..off + c.data.len()].copy_from_slice(&c.data);
    }
    (base, out)
}

/// Data bytes per Intel HEX data record (as `objcopy -O ihex`).
const HEX_RECORD_BYTES: usize = 16;

/// Intel HEX (I32HEX) of chunks: extended linear address records wherever the upper 16 address
/// bits change, 16-byte data records that never cross a 64 KiB boundary, an optional start
/// linear address record (the entry point), the end-of-file record.
pub fn to_hex(chunks: &[Chunk], entry: Option<u32>) -> Result<String, ihex::WriterError> {
    let mut records = Vec::new();
    let mut upper: Option<u16> = None;
    for c in chunks {
        let mut addr = u64::from(c.address);
        let mut rest = &c.data[..];
        while !rest.is_empty() {
            let hi = (addr >> 16) as u16;
            if upper != Some(hi) {
                records.push(ihex::Record::ExtendedLinearAddress(hi));
                upper = Some(hi);
            }
            let lo = (addr & 0xFFFF) as usize;
            let n = rest.len().min(HEX_RECORD_BYTES).min(0x1_0000 - lo);
            records.push(ihex::Record::Data {
                offset: lo as u16,
                value: rest[..n].to_vec(),
            });
            rest = &rest[n..];
            addr += n as u64;
        }
    }
    if let Some(e) = entry {
        records.push(ihex::Record::StartLinearAddress(e));
    }
    records.push(ihex::Record::EndOfFile);
    ihex::create_object_file_representation(&records)
}

/// Writes `bytes` to `path` all or nothing: into a temporary file beside it, then renamed over
/// it, so a failure never leaves a partial image (nor an earlier image half overwritten).
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other("output path has no file name"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".{}.tmp", std::process::id()));
    let tmp = dir.join(tmp_name);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_splits_at_64k_boundaries_and_bin_fills_gaps() {
        let chunks = vec![
            Chunk {
                address: 0x0800_FFF8,
                data: (0..20).collect(),
            },
            Chunk {
                address: 0x0801_0020,
                data: vec![0xAA; 3],
            },
        ];
        let hex = to_hex(&chunks, Some(0x0800_0101)).unwrap();
        let mut reader = ihex::Reader::new(&hex);
        let mut upper = 0u32;
        let mut got = std::collections::BTreeMap::new();
        let mut start = None;
        for r in &mut reader {
            match r.unwrap() {
                ihex::Record::ExtendedLinearAddress(h) => upper = u32::from(h) << 16,
                ihex::Record::Data { offset, value } => {
                    for (i, b) in value.iter().enumerate() {
                        got.insert(upper + u32::from(offset) + i as u32, *b);
                    }
                }
                ihex::Record::StartLinearAddress(e) => start = Some(e),
                _ => {}
            }
        }
        assert_eq!(start, Some(0x0800_0101));
        assert_eq!(got.len(), 23);
        assert_eq!(got[&0x0800_FFF8], 0);
        assert_eq!(got[&0x0801_0003], 11);
        assert_eq!(got[&0x0801_0022], 0xAA);
        let (base, bin) = to_bin(&chunks);
        assert_eq!(base, 0x0800_FFF8);
        assert_eq!(bin.len(), 0x0801_0023 - 0x0800_FFF8);
        assert_eq!(bin[19], 19);
        assert_eq!(bin[20], 0xFF);
        assert_eq!(bin[0x28], 0xAA);
    }
}
