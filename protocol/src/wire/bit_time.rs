//! How long a frame occupies the bus: bit counts of classic CAN 2.0 frames incl. bit stuffing.
//!
//! Counted: SOF, arbitration, control, data, CRC-15 (all subject to stuffing), then CRC delimiter,
//! ACK slot, ACK delimiter, 7-bit EOF and the 3-bit intermission (13 bits, never stuffed). So
//! back-to-back frames at bit rate `r` take `frame_bits / r` seconds each.
//!
//! * Exact: the stuffable bits are built, CRC-15 (poly 0x4599, ISO 11898-1) computed over SOF..data,
//!   and a stuff bit counted after every five equal bits (the stuff bit starts the next run).
//! * Worst case: `⌊(s − 1) / 4⌋` stuff bits for `s` stuffable bits (s = 34 + 8n standard, 54 + 8n
//!   extended), e.g. 135 bits for an 8-byte standard frame.

use super::CanFrame;
use embedded_can::{Frame, Id};

/// Bits that are never stuffed: CRC delimiter, ACK slot, ACK delimiter, EOF (7), intermission (3).
const TAIL_BITS: u32 = 13;

struct Bits {
    bits: [u8; 160],
    len: usize,
}

impl Bits {
    fn push(&mut self, value: u32, width: u32) {
        for i in (0..width).rev() {
            self.bits[self.len] = ((value >> i) & 1) as u8;
            self.len += 1;
        }
    }
}

fn stuffable(frame: &CanFrame) -> Bits {
    let mut b = Bits {
        bits: [0; 160],
        len: 0,
    };
    let rtr = u32::from(frame.is_remote_frame());
    b.push(0, 1); // SOF
    match frame.id() {
        Id::Standard(id) => {
            b.push(u32::from(id.as_raw()), 11);
            b.push(rtr, 1);
            b.push(0, 1); // IDE
            b.push(0, 1); // r0
        }
        Id::Extended(id) => {
            let raw = id.as_raw();
            b.push(raw >> 18, 11);
            b.push(1, 1); // SRR
            b.push(1, 1); // IDE
            b.push(raw & 0x3FFFF, 18);
            b.push(rtr, 1);
            b.push(0, 2); // r1, r0
        }
    }
    b.push(frame.dlc() as u32, 4);
    for &byte in frame.data() {
        b.push(u32::from(byte), 8);
    }
    let crc = crc15(&b.bits[..b.len]);
    b.push(u32::from(crc), 15);
    b
}

/// CRC-15/CAN over a bit sequence (one bit per byte, MSB-first order).
pub fn crc15(bits: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &bit in bits {
        let next = (bit & 1) ^ ((crc >> 14) as u8 & 1);
        crc = (crc << 1) & 0x7FFF;
        if next != 0 {
            crc ^= 0x4599;
        }
    }
    crc
}

/// Stuff bits inserted into a bit sequence (after five equal bits, one of the opposite value).
fn stuff_count(bits: &[u8]) -> u32 {
    let mut count = 0;
    let mut run = 0;
    let mut last = 2u8;
    for &bit in bits {
        if bit == last {
            run += 1;
        } else {
            last = bit;
            run = 1;
        }
        if run == 5 {
            count += 1;
            last ^= 1; // the stuff bit
            run = 1;
        }
    }
    count
}

/// The bit counts of one frame on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameBits {
    /// SOF through the CRC sequence, after bit stuffing (where an error flag starts when the
    /// receivers find the CRC wrong).
    pub stuffed_through_crc: u32,
    /// Stuff bits inserted.
    pub stuff_bits: u32,
    /// Whole frame: `stuffed_through_crc` + CRC delimiter, ACK slot, ACK delimiter, EOF (7) and the
    /// 3-bit intermission.
    pub total: u32,
}

/// Exact bit counts of `frame` (ISO 11898-1 classic frame, data or remote; see the module doc).
pub fn frame_bit_counts(frame: &CanFrame) -> FrameBits {
    let b = stuffable(frame);
    let stuff = stuff_count(&b.bits[..b.len]);
    let through_crc = b.len as u32 + stuff;
    FrameBits {
        stuffed_through_crc: through_crc,
        stuff_bits: stuff,
        total: through_crc + TAIL_BITS,
    }
}

/// Bits `frame` occupies on the bus (see the module doc), with its exact stuffing or the worst case.
pub fn frame_bits(frame: &CanFrame, worst_case_stuffing: bool) -> u32 {
    if !worst_case_stuffing {
        return frame_bit_counts(frame).total;
    }
    let data_bits = 8 * frame.data().len() as u32;
    let s = if frame.is_extended() { 54 } else { 34 } + data_bits;
    s + (s - 1) / 4 + TAIL_BITS
}

/// Bus time of `frame` in nanoseconds at `bitrate` bit/s (1 Mbit/s → 1000 ns per bit).
pub fn frame_time_ns(frame: &CanFrame, bitrate: u32, worst_case_stuffing: bool) -> u64 {
    u64::from(frame_bits(frame, worst_case_stuffing)) * 1_000_000_000 / u64::from(bitrate.max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_case_known_values() {
        let f8 = CanFrame::new_standard(0x123, &[0; 8]).unwrap();
        assert_eq!(frame_bits(&f8, true), 135);
        let f0 = CanFrame::new_standard(0x080, &[]).unwrap();
        assert_eq!(frame_bits(&f0, true), 34 + 8 + 13);
    }

    #[test]
    fn crc15_check_value() {
        // CRC-15/CAN catalogue check value over the bytes "123456789", fed MSB first.
        let mut bits = [0u8; 72];
        for (i, byte) in b"123456789".iter().enumerate() {
            for k in 0..8 {
                bits[i * 8 + k] = (byte >> (7 - k)) & 1;
            }
        }
        assert_eq!(crc15(&bits), 0x059E);
        assert_eq!(
            crc::Crc::<u16>::new(&crc::CRC_15_CAN).checksum(b"123456789"),
            0x059E
        );
    }

    #[test]
    fn crc15_of_zero_bits_is_zero_and_of_a_single_one_is_the_polynomial() {
        assert_eq!(crc15(&[0; 40]), 0);
        // One '1' bit shifted through an all-zero register leaves the polynomial.
        assert_eq!(crc15(&[1]), 0x4599);
    }

    /// Oracle: the `crc` crate's CRC-15/CAN over bytes. Leading zero bits do not change a CRC
    /// with initial value 0, so 5 zero bits before SOF make a standard frame's SOF..data
    /// (19 + 8·len bits) byte-aligned.
    #[test]
    fn crc15_matches_crc_crate_on_byte_aligned_frames() {
        let can = crc::Crc::<u16>::new(&crc::CRC_15_CAN);
        let mut x: u64 = 5;
        let mut next = |n: u64| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 33) % n
        };
        for _ in 0..200 {
            let id = next(0x800) as u32;
            let len = next(9) as usize;
            let data: [u8; 8] = core::array::from_fn(|_| next(256) as u8);
            let mut b = Bits {
                bits: [0; 160],
                len: 0,
            };
            b.push(0, 5); // padding
            b.push(0, 1); // SOF
            b.push(id, 11);
            b.push(0, 3); // RTR, IDE, r0
            b.push(len as u32, 4);
            for &d in &data[..len] {
                b.push(u32::from(d), 8);
            }
            let mut bytes = [0u8; 20];
            let n = b.len / 8;
            for (i, c) in b.bits[..b.len].chunks(8).enumerate() {
                bytes[i] = c.iter().fold(0u8, |a, &x| a << 1 | x);
            }
            assert_eq!(
                crc15(&b.bits[5..b.len]),
                can.checksum(&bytes[..n]),
                "id {id:#x} data {:02x?}",
                &data[..len]
            );
        }
    }

    #[test]
    fn stuffing_rule() {
        assert_eq!(stuff_count(&[0, 0, 0, 0, 0]), 1);
        // 00000 (stuff 1) 1111 → the stuff bit plus four 1s is a run of 5 → second stuff bit
        assert_eq!(stuff_count(&[0, 0, 0, 0, 0, 1, 1, 1, 1]), 2);
        assert_eq!(stuff_count(&[0, 1, 0, 1, 0, 1]), 0);
        assert_eq!(stuff_count(&[0; 10]), 2);
    }

    #[test]
    fn exact_counts_known_values() {
        // Counted by hand: id 0x000, DLC 0 → SOF + 11 id + RTR + IDE + r0 + DLC are 19 dominant
        // bits (4 stuff bits), then the CRC-15 of all-zero input is 0 (2 more) = 34 + 6 stuffable.
        let b = frame_bit_counts(&CanFrame::new_standard(0x000, &[]).unwrap());
        assert_eq!((b.stuff_bits, b.stuffed_through_crc, b.total), (6, 40, 53));
    }

    #[test]
    fn exact_between_unstuffed_and_worst() {
        for data in [[0u8; 8], [0xFF; 8], [0x55; 8], [0x0F; 8]] {
            let f = CanFrame::new_standard(0x585, &data).unwrap();
            let exact = frame_bits(&f, false);
            assert!(
                exact >= 34 + 64 + 13 && exact <= frame_bits(&f, true),
                "{exact}"
            );
        }
        // Alternating data has few stuff bits; all-zero data has many.
        let z = CanFrame::new_standard(0x000, &[0; 8]).unwrap();
        let a = CanFrame::new_standard(0x555, &[0x55; 8]).unwrap();
        assert!(frame_bits(&z, false) > frame_bits(&a, false) + 10);
    }
}
