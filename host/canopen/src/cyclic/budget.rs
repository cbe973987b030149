//! The bus budget of one control period: which frames cross the bus per cycle and how long they
//! take, from the classic-CAN frame bit lengths of `protocol::wire::bit_time` (worst-case
//! stuffing, 3-bit intermission included).
//!
//! Per cycle: 1 SYNC (0 bytes), ⌈N/4⌉ torque group RPDOs (2 bytes per joint, `protocol::pdo`),
//! N TPDOs (8 bytes position + velocity, or 4 bytes position only), and the host heartbeat
//! (1 byte) amortized over its period, and the LSS probe for modules plugged in while the arm
//! runs (*identify non-configured remote slave*, 8 bytes, [`protocol::lss::UnconfiguredProbe`])
//! amortized over its period — an answer (8 bytes) only comes once, when a module was plugged in,
//! and is not counted. The architecture's bound counts the first three.

use protocol::lss::UnconfiguredProbe;
use protocol::pdo::TorqueGroup;
use protocol::wire::CanFrame;
use protocol::wire::bit_time::frame_bits;

pub use protocol::master::cyclic::TpdoLayout;

/// Frames and worst-case bits of one control period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CycleBudget {
    /// Frames per cycle (SYNC + torque RPDOs + TPDOs; heartbeat not counted).
    pub frames: u32,
    /// Bits per cycle of those frames, worst-case stuffing.
    pub bits: u32,
    /// Host heartbeat bits per cycle, amortized (fractional).
    pub heartbeat_bits: f64,
    /// LSS probe bits per cycle, amortized (fractional; 0 without a probe).
    pub lss_probe_bits: f64,
    /// Bus load `(bits + heartbeat_bits + lss_probe_bits) · rate / bitrate`.
    pub load: f64,
    /// Bus time of the cycle's frames, µs.
    pub bus_us: f64,
}

fn bits_of(len: usize) -> u32 {
    let zeros = [0u8; 8];
    CanFrame::new_standard(0x7FF, &zeros[..len.min(8)]).map_or(0, |f| frame_bits(&f, true))
}

/// The budget of `joints` joints with `tpdo` at `rate_hz` on `bitrate` bit/s, with a host
/// heartbeat every `heartbeat_period_s` seconds and an LSS probe every `lss_probe_period_s`
/// seconds (0 = none).
pub fn cycle_budget(
    joints: usize,
    tpdo: TpdoLayout,
    rate_hz: f64,
    bitrate: u32,
    heartbeat_period_s: f64,
    lss_probe_period_s: f64,
) -> CycleBudget {
    let mut frames = 1u32;
    let mut bits = bits_of(0);
    let mut left = joints;
    while left > 0 {
        let k = left.min(TorqueGroup::JOINTS_PER_FRAME);
        bits += bits_of(2 * k);
        frames += 1;
        left -= k;
    }
    bits += joints as u32 * bits_of(tpdo.bytes());
    frames += joints as u32;
    let heartbeat_bits = if heartbeat_period_s > 0.0 {
        f64::from(bits_of(1)) / (heartbeat_period_s * rate_hz)
    } else {
        0.0
    };
    let lss_probe_bits = if lss_probe_period_s > 0.0 {
        f64::from(UnconfiguredProbe::REQUEST_BITS) / (lss_probe_period_s * rate_hz)
    } else {
        0.0
    };
    let bitrate_f = f64::from(bitrate.max(1));
    CycleBudget {
        frames,
        bits,
        heartbeat_bits,
        lss_probe_bits,
        load: (f64::from(bits) + heartbeat_bits + lss_probe_bits) * rate_hz / bitrate_f,
        bus_us: f64::from(bits) / bitrate_f * 1e6,
    }
}

/// The mapping the master uses (heartbeat and probe periods as in [`cycle_budget`]):
/// position + velocity if its load stays within `max_load`,
/// else position only if that fits, else `None`.
pub fn choose_layout(
    joints: usize,
    rate_hz: f64,
    bitrate: u32,
    heartbeat_period_s: f64,
    lss_probe_period_s: f64,
    max_load: f64,
) -> (Option<TpdoLayout>, CycleBudget) {
    let full = cycle_budget(
        joints,
        TpdoLayout::PositionVelocity,
        rate_hz,
        bitrate,
        heartbeat_period_s,
        lss_probe_period_s,
    );
    if full.load <= max_load {
        return (Some(TpdoLayout::PositionVelocity), full);
    }
    let compact = cycle_budget(
        joints,
        TpdoLayout::PositionOnly,
        rate_hz,
        bitrate,
        heartbeat_period_s,
        lss_probe_period_s,
    );
    if compact.load <= max_load {
        (Some(TpdoLayout::PositionOnly), compact)
    } else {
        (None, compact)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_bits_by_hand() {
        // Worst case, standard frame, n bytes: s = 34 + 8n stuffable bits, ⌊(s−1)/4⌋ stuff bits,
        // + 13 fixed: n = 0 → 34 + 8 + 13 = 55; n = 4 → 66 + 16 + 13 = 95; n = 8 → 98 + 24 + 13 = 135.
        assert_eq!(bits_of(0), 55);
        assert_eq!(bits_of(4), 95);
        assert_eq!(bits_of(8), 135);
        assert_eq!(bits_of(2), 34 + 16 + 12 + 13);
    }

    #[test]
    fn six_joints_at_1khz_need_the_compact_tpdo() {
        // SYNC 55 + RPDO 8 B 135 + RPDO 4 B 95 + 6 × 135 = 1095 bits per ms > 1 Mbit/s.
        let full = cycle_budget(6, TpdoLayout::PositionVelocity, 1000.0, 1_000_000, 0.0, 0.0);
        assert_eq!((full.frames, full.bits), (9, 1095));
        // Compact: 55 + 135 + 95 + 6 × 95 = 855 bits → 85.5 %.
        let (l, b) = choose_layout(6, 1000.0, 1_000_000, 0.0, 0.0, 0.9);
        assert_eq!(l, Some(TpdoLayout::PositionOnly));
        assert_eq!(b.bits, 855);
        assert!((b.load - 0.855).abs() < 1e-12);
        // 500 Hz: the full TPDO fits (54.75 %).
        let (l, b) = choose_layout(6, 500.0, 1_000_000, 0.0, 0.0, 0.9);
        assert_eq!(l, Some(TpdoLayout::PositionVelocity));
        assert!((b.load - 0.5475).abs() < 1e-12);
        // 2 kHz: nothing fits.
        assert_eq!(choose_layout(6, 2000.0, 1_000_000, 0.0, 0.0, 0.9).0, None);
    }

    #[test]
    fn the_lss_probe_counts_one_8_byte_frame_per_probe_period() {
        // 135 bits every 200 ms at 1 kHz: 135 / 200 = 0.675 bits per cycle, 0.0675 % load.
        let quiet = cycle_budget(6, TpdoLayout::PositionOnly, 1000.0, 1_000_000, 0.0, 0.0);
        let probed = cycle_budget(6, TpdoLayout::PositionOnly, 1000.0, 1_000_000, 0.0, 0.2);
        assert!((probed.lss_probe_bits - 0.675).abs() < 1e-12);
        assert!((probed.load - quiet.load - 0.000_675).abs() < 1e-12);
        assert_eq!((probed.frames, probed.bits), (quiet.frames, quiet.bits));
        // It is part of the layout choice: 6 joints at 1 kHz compact are 85.5 %; a probe every
        // cycle (135 bits → 99 %) pushes them over a 90 % limit.
        let (l, b) = choose_layout(6, 1000.0, 1_000_000, 0.0, 0.001, 0.9);
        assert_eq!(l, None);
        assert!((b.load - 0.99).abs() < 1e-12);
    }
}
