//! The lower bound of commissioning bus time that issue 15 sets as the goal's yardstick.
//!
//! It counts only the frames no master can avoid when the host knows nothing, at their
//! *unstuffed* CAN length (standard identifier: 47 + 8·DLC bits, 3-bit intermission included),
//! back to back:
//!
//! * the NMT *reset communication* (DLC 2);
//! * per module: its boot-up (DLC 1), LSS *configure node-ID* + its answer (DLC 8 each), the six
//!   frames of the SDO block upload protocol (initiate request and response, start, block
//!   acknowledgement, end, end response; DLC 8 each) and the record's ⌈len/7⌉ block segments
//!   (DLC 8 each).
//!
//! Everything else a real run needs — the LSS un-configure, the 0x1018:4 serial read, windows
//! nobody answers, latencies — is what the master adds on top.

/// Bits of a classic CAN data frame with an 11-bit identifier and `dlc` data bytes, without
/// stuffing bits, including the 3-bit intermission: 47 + 8·DLC.
pub const fn unstuffed_frame_bits(dlc: u8) -> u32 {
    47 + 8 * dlc as u32
}

/// The bound: frame count and total bits (divide by the bit rate for time).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CommissionBound {
    /// Frames counted.
    pub frames: u32,
    /// Their bits, unstuffed.
    pub bits: u64,
}

impl CommissionBound {
    /// Duration at `bitrate` bit/s, in microseconds (rounded down).
    pub fn micros_at(&self, bitrate: u32) -> u64 {
        if bitrate == 0 {
            return u64::MAX;
        }
        self.bits * 1_000_000 / u64::from(bitrate)
    }
}

/// The bound for modules whose encoded records have these lengths (bytes), in chain order.
pub fn commission_bound(record_lens: &[usize]) -> CommissionBound {
    let mut b = CommissionBound::default();
    let mut add = |n: usize, dlc: u8| {
        let n = u32::try_from(n).unwrap_or(u32::MAX);
        b.frames = b.frames.saturating_add(n);
        b.bits = b
            .bits
            .saturating_add(u64::from(n) * u64::from(unstuffed_frame_bits(dlc)));
    };
    add(1, 2);
    for &len in record_lens {
        add(1, 1); // boot-up
        add(2, 8); // configure node-ID + answer
        add(6, 8); // block upload protocol frames
        add(len.div_ceil(7), 8); // block segments
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bound_counts_the_issues_frames_by_hand() {
        // Two modules with records of 187 and 79 bytes: segments 27 and 12.
        let b = commission_bound(&[187, 79]);
        // NMT 1 + per module (boot-up 1 + LSS 2 + block protocol 6) + segments.
        assert_eq!(b.frames, 1 + 2 * 9 + 27 + 12);
        // NMT: 47 + 16 = 63 bits; boot-up 55; every other frame 111.
        let bits = 63 + 2 * 55 + (2 * 8 + 27 + 12) * 111;
        assert_eq!(b.bits, bits);
        assert_eq!(b.micros_at(1_000_000), bits);
        assert_eq!(b.micros_at(500_000), bits * 2);
        assert_eq!(commission_bound(&[]).bits, 63);
    }
}
