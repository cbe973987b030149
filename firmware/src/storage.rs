//! Power-loss-safe record storage on NOR flash: two slots (double buffer).
//!
//! Slot layout (offsets from the slot start, little-endian):
//!
//! | offset | size | field |
//! |-------:|-----:|-------|
//! | 0  | 4 | magic [`MAGIC`] |
//! | 4  | 4 | sequence number (higher = newer) |
//! | 8  | 4 | data length, bytes |
//! | 12 | 4 | CRC-32 (ISO-HDLC) of the data |
//! | 16 | 4 | CRC-32 of bytes 0..16 (header CRC) |
//! | 20 | 12 | reserved, erased (0xFF) |
//! | 32 | len | data, padded with 0xFF to the flash write size |
//!
//! A store erases the *inactive* slot, programs the data, reads it back and checks its CRC, and
//! only then programs the header (the commit mark), header CRC last. An interrupted store therefore
//! leaves the inactive slot blank, with a header whose CRC fails, or with data whose CRC fails:
//! [`RecordStore::load`] then still finds the complete old record in the other slot. The storage
//! layer treats the record as an opaque byte blob; decoding and validation belong to the caller.

use crc::{CRC_32_ISO_HDLC, Crc};
use embedded_storage::nor_flash::{NorFlash, NorFlashError, NorFlashErrorKind};

/// Marks a committed slot header ("MRRS", modrob record store, v1).
pub const MAGIC: u32 = 0x5352_524D;
/// Bytes reserved for the header at the start of each slot; data starts here.
pub const HEADER_SPACE: usize = 32;
/// Bytes of header actually used (magic, sequence, length, data CRC, header CRC).
const HEADER_LEN: usize = 20;
/// Scratch chunk for programming and read-back; a multiple of every supported write size.
const CHUNK: usize = 64;

const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Why one slot does not hold a valid record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SlotFault {
    /// Header area fully erased: nothing was ever committed here.
    Blank,
    /// First word is not [`MAGIC`].
    BadMagic { found: u32 },
    /// Header CRC (offset 16) does not match bytes 0..16.
    HeaderCrc { stored: u32, computed: u32 },
    /// Length field (offset 8) larger than the slot's capacity.
    Length { len: u32, capacity: u32 },
    /// Data CRC (offset 12) does not match the data.
    DataCrc { stored: u32, computed: u32 },
}

/// Flash operation that failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FlashOp {
    Read,
    Write,
    Erase,
}

/// Errors of [`RecordStore`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StorageError {
    /// Both slots blank: no record was ever committed (or the region was erased).
    Empty,
    /// No slot holds a valid record, and at least one is not blank: the fault of each slot.
    Corrupt { slots: [SlotFault; 2] },
    /// The flash driver failed at `offset` (absolute, bytes).
    Flash {
        op: FlashOp,
        offset: u32,
        kind: NorFlashErrorKind,
    },
    /// Read-back after programming differs from what was written (slot index, absolute offset).
    Verify { slot: u8, offset: u32 },
    /// `load` buffer shorter than the stored record.
    BufferTooSmall { needed: usize, available: usize },
    /// `store` data longer than a slot can hold.
    TooLarge { len: usize, capacity: usize },
    /// Region geometry unusable with this flash (explains which constraint failed).
    Geometry(&'static str),
}

impl core::fmt::Display for StorageError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            StorageError::Empty => write!(f, "record storage is empty (both slots blank)"),
            StorageError::Corrupt { slots } => write!(
                f,
                "no valid record: slot 0: {:?}; slot 1: {:?}",
                slots[0], slots[1]
            ),
            StorageError::Flash { op, offset, kind } => {
                write!(f, "flash {op:?} failed at offset {offset:#x}: {kind:?}")
            }
            StorageError::Verify { slot, offset } => {
                write!(
                    f,
                    "flash read-back mismatch in slot {slot} at offset {offset:#x}"
                )
            }
            StorageError::BufferTooSmall { needed, available } => write!(
                f,
                "record of {needed} bytes does not fit the {available}-byte buffer"
            ),
            StorageError::TooLarge { len, capacity } => write!(
                f,
                "record of {len} bytes exceeds the slot capacity of {capacity} bytes"
            ),
            StorageError::Geometry(why) => write!(f, "record region geometry: {why}"),
        }
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for StorageError {
    fn format(&self, f: defmt::Formatter) {
        match self {
            StorageError::Empty => defmt::write!(f, "Empty"),
            StorageError::Corrupt { slots } => {
                defmt::write!(f, "Corrupt {{ {}, {} }}", slots[0], slots[1])
            }
            StorageError::Flash { op, offset, .. } => {
                defmt::write!(f, "Flash {{ {}, offset {=u32:#x} }}", op, offset)
            }
            StorageError::Verify { slot, offset } => {
                defmt::write!(f, "Verify {{ slot {=u8}, offset {=u32:#x} }}", slot, offset)
            }
            StorageError::BufferTooSmall { needed, available } => {
                defmt::write!(
                    f,
                    "BufferTooSmall {{ {=usize} > {=usize} }}",
                    needed,
                    available
                )
            }
            StorageError::TooLarge { len, capacity } => {
                defmt::write!(f, "TooLarge {{ {=usize} > {=usize} }}", len, capacity)
            }
            StorageError::Geometry(why) => defmt::write!(f, "Geometry({=str})", why),
        }
    }
}

/// A valid slot found by a scan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Committed {
    slot: u8,
    seq: u32,
    len: u32,
}

/// Double-buffered, CRC-guarded record storage over a [`NorFlash`] region.
///
/// The region is `2 × slot_size` bytes at `base`; both must be multiples of the flash erase size.
/// Holds no buffer of its own beyond a 64-byte scratch chunk on the stack.
pub struct RecordStore<F: NorFlash> {
    flash: F,
    base: u32,
    slot_size: u32,
}

impl<F: NorFlash> RecordStore<F> {
    /// Storage in `[base, base + 2·slot_size)` of `flash`.
    ///
    /// Fails with [`StorageError::Geometry`] if the region is misaligned, does not fit the flash,
    /// or the flash's write/read size does not divide the 32-byte header space.
    pub fn new(flash: F, base: u32, slot_size: u32) -> Result<Self, StorageError> {
        let erase = F::ERASE_SIZE as u32;
        if F::WRITE_SIZE == 0 || !HEADER_SPACE.is_multiple_of(F::WRITE_SIZE) {
            return Err(StorageError::Geometry(
                "flash write size must divide the 32-byte header",
            ));
        }
        if F::READ_SIZE == 0 || !HEADER_SPACE.is_multiple_of(F::READ_SIZE) {
            return Err(StorageError::Geometry(
                "flash read size must divide the 32-byte header",
            ));
        }
        if erase == 0 || !base.is_multiple_of(erase) || !slot_size.is_multiple_of(erase) {
            return Err(StorageError::Geometry(
                "base and slot size must be multiples of the erase size",
            ));
        }
        if (slot_size as usize) <= HEADER_SPACE {
            return Err(StorageError::Geometry("slot too small for the header"));
        }
        let end = u64::from(base) + 2 * u64::from(slot_size);
        if end > flash.capacity() as u64 {
            return Err(StorageError::Geometry(
                "region extends past the flash capacity",
            ));
        }
        Ok(RecordStore {
            flash,
            base,
            slot_size,
        })
    }

    /// Largest record a slot holds, bytes.
    pub fn capacity(&self) -> usize {
        self.slot_size as usize - HEADER_SPACE
    }

    /// The flash, e.g. for a test to inspect it.
    pub fn flash(&self) -> &F {
        &self.flash
    }

    /// The flash, mutably (e.g. to inject a fault in a simulation).
    pub fn flash_mut(&mut self) -> &mut F {
        &mut self.flash
    }

    /// Gives the flash back.
    pub fn into_flash(self) -> F {
        self.flash
    }

    /// Copies the newest valid record into `buf`; returns its length, bytes.
    pub fn load(&mut self, buf: &mut [u8]) -> Result<usize, StorageError> {
        let c = self.newest()?;
        let len = c.len as usize;
        if len > buf.len() {
            return Err(StorageError::BufferTooSmall {
                needed: len,
                available: buf.len(),
            });
        }
        let off = self.slot_start(c.slot) + HEADER_SPACE as u32;
        self.read(off, &mut buf[..len])?;
        // The scan checked the CRC; a second check guards against a flash that changed since.
        let computed = CRC32.checksum(&buf[..len]);
        let stored = self.read_header(c.slot)?.data_crc;
        if computed != stored {
            return Err(StorageError::Corrupt {
                slots: self.scan_faults(),
            });
        }
        Ok(len)
    }

    /// Length of the newest valid record without reading it.
    pub fn stored_len(&mut self) -> Result<usize, StorageError> {
        Ok(self.newest()?.len as usize)
    }

    /// Commits `data` as the new record. On success the next [`load`](Self::load) returns it; on
    /// any failure (including power loss at any instant) the previous record stays loadable.
    pub fn store(&mut self, data: &[u8]) -> Result<(), StorageError> {
        if data.len() > self.capacity() {
            return Err(StorageError::TooLarge {
                len: data.len(),
                capacity: self.capacity(),
            });
        }
        let (target, seq) = match self.newest() {
            Ok(c) => (1 - c.slot, c.seq.wrapping_add(1)),
            Err(StorageError::Empty | StorageError::Corrupt { .. }) => (0, 1),
            Err(e) => return Err(e),
        };
        let start = self.slot_start(target);
        self.flash
            .erase(start, start + self.slot_size)
            .map_err(|e| flash_err(FlashOp::Erase, start, e))?;

        // 1. Data, in write-size-padded chunks.
        let data_start = start + HEADER_SPACE as u32;
        let mut chunk = [0xFFu8; CHUNK];
        for (i, piece) in data.chunks(CHUNK).enumerate() {
            chunk.fill(0xFF);
            chunk[..piece.len()].copy_from_slice(piece);
            let n = round_up(piece.len(), F::WRITE_SIZE);
            let off = data_start + (i * CHUNK) as u32;
            self.flash
                .write(off, &chunk[..n])
                .map_err(|e| flash_err(FlashOp::Write, off, e))?;
        }
        // 2. Verify the data before committing.
        for (i, piece) in data.chunks(CHUNK).enumerate() {
            let off = data_start + (i * CHUNK) as u32;
            self.read(off, &mut chunk[..piece.len()])?;
            if chunk[..piece.len()] != *piece {
                return Err(StorageError::Verify {
                    slot: target,
                    offset: off,
                });
            }
        }
        // 3. Commit: the header, its CRC in the last word programmed.
        let header = Header {
            magic: MAGIC,
            seq,
            len: data.len() as u32,
            data_crc: CRC32.checksum(data),
        }
        .to_bytes();
        let mut hbuf = [0xFFu8; HEADER_SPACE];
        hbuf[..HEADER_LEN].copy_from_slice(&header);
        let n = round_up(HEADER_LEN, F::WRITE_SIZE);
        self.flash
            .write(start, &hbuf[..n])
            .map_err(|e| flash_err(FlashOp::Write, start, e))?;
        let mut back = [0u8; HEADER_SPACE];
        self.read(start, &mut back)?;
        if back[..HEADER_LEN] != header {
            return Err(StorageError::Verify {
                slot: target,
                offset: start,
            });
        }
        debug!(
            "record stored: slot {}, seq {}, {} bytes",
            target,
            seq,
            data.len()
        );
        Ok(())
    }

    fn slot_start(&self, slot: u8) -> u32 {
        self.base + u32::from(slot) * self.slot_size
    }

    fn read(&mut self, offset: u32, buf: &mut [u8]) -> Result<(), StorageError> {
        self.flash
            .read(offset, buf)
            .map_err(|e| flash_err(FlashOp::Read, offset, e))
    }

    fn read_header(&mut self, slot: u8) -> Result<Header, StorageError> {
        let mut raw = [0u8; HEADER_SPACE];
        self.read(self.slot_start(slot), &mut raw)?;
        let mut h = [0u8; HEADER_LEN];
        h.copy_from_slice(&raw[..HEADER_LEN]);
        Ok(Header::from_bytes(&h).0)
    }

    /// Checks one slot: its committed record, or why it has none.
    fn check(&mut self, slot: u8) -> Result<Result<Committed, SlotFault>, StorageError> {
        let start = self.slot_start(slot);
        let mut raw = [0u8; HEADER_SPACE];
        self.read(start, &mut raw)?;
        if raw[..HEADER_LEN].iter().all(|&b| b == 0xFF) {
            return Ok(Err(SlotFault::Blank));
        }
        let mut h = [0u8; HEADER_LEN];
        h.copy_from_slice(&raw[..HEADER_LEN]);
        let (hdr, stored_hcrc) = Header::from_bytes(&h);
        if hdr.magic != MAGIC {
            return Ok(Err(SlotFault::BadMagic { found: hdr.magic }));
        }
        let computed = CRC32.checksum(&h[..16]);
        if computed != stored_hcrc {
            return Ok(Err(SlotFault::HeaderCrc {
                stored: stored_hcrc,
                computed,
            }));
        }
        let capacity = self.capacity() as u32;
        if hdr.len > capacity {
            return Ok(Err(SlotFault::Length {
                len: hdr.len,
                capacity,
            }));
        }
        let mut digest = CRC32.digest();
        let mut chunk = [0u8; CHUNK];
        let mut done = 0u32;
        while done < hdr.len {
            let n = (hdr.len - done).min(CHUNK as u32) as usize;
            self.read(start + HEADER_SPACE as u32 + done, &mut chunk[..n])?;
            digest.update(&chunk[..n]);
            done += n as u32;
        }
        let computed = digest.finalize();
        if computed != hdr.data_crc {
            return Ok(Err(SlotFault::DataCrc {
                stored: hdr.data_crc,
                computed,
            }));
        }
        Ok(Ok(Committed {
            slot,
            seq: hdr.seq,
            len: hdr.len,
        }))
    }

    /// The valid slot with the highest sequence number (ties: slot 0).
    fn newest(&mut self) -> Result<Committed, StorageError> {
        let a = self.check(0)?;
        let b = self.check(1)?;
        match (a, b) {
            (Ok(a), Ok(b)) => Ok(if b.seq > a.seq { b } else { a }),
            (Ok(a), Err(_)) => Ok(a),
            (Err(_), Ok(b)) => Ok(b),
            (Err(SlotFault::Blank), Err(SlotFault::Blank)) => Err(StorageError::Empty),
            (Err(fa), Err(fb)) => Err(StorageError::Corrupt { slots: [fa, fb] }),
        }
    }

    fn scan_faults(&mut self) -> [SlotFault; 2] {
        let mut out = [SlotFault::Blank; 2];
        for (slot, o) in out.iter_mut().enumerate() {
            if let Ok(Err(f)) = self.check(slot as u8) {
                *o = f;
            }
        }
        out
    }
}

#[derive(Clone, Copy, Debug)]
struct Header {
    magic: u32,
    seq: u32,
    len: u32,
    data_crc: u32,
}

impl Header {
    fn to_bytes(self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0..4].copy_from_slice(&self.magic.to_le_bytes());
        b[4..8].copy_from_slice(&self.seq.to_le_bytes());
        b[8..12].copy_from_slice(&self.len.to_le_bytes());
        b[12..16].copy_from_slice(&self.data_crc.to_le_bytes());
        let crc = CRC32.checksum(&b[..16]);
        b[16..20].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// The header and its stored header CRC.
    fn from_bytes(b: &[u8; HEADER_LEN]) -> (Header, u32) {
        let w = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        (
            Header {
                magic: w(0),
                seq: w(4),
                len: w(8),
                data_crc: w(12),
            },
            w(16),
        )
    }
}

fn round_up(n: usize, to: usize) -> usize {
    n.div_ceil(to) * to
}

fn flash_err<E: NorFlashError>(op: FlashOp, offset: u32, e: E) -> StorageError {
    StorageError::Flash {
        op,
        offset,
        kind: e.kind(),
    }
}
