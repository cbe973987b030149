//! Range-checked numeric flags: every numeric flag of every subcommand parses through one of these
//! clap value parsers, so NaN, infinities and out-of-range numbers are refused at parse time with
//! a message naming the flag (clap's prefix) and its range, e.g.
//! `invalid value '1e300' for '--duration <DURATION>': 1e300 is out of range 0 < S <= 86400 s`.
//!
//! Seeds (`--seed`, `--plant-seed`) and module serials (`--order`) take any value of their integer
//! type: their range is the whole type.

use modrob_records::input::MAX_DURATION_S;

/// A finite real `v` with `lo < v ≤ hi` (`lo_open`) or `lo ≤ v ≤ hi`; `sym` names the value in
/// the message (`S`, `HZ`, …) and `unit` its unit.
pub fn real(
    lo: f64,
    lo_open: bool,
    hi: f64,
    sym: &'static str,
    unit: &'static str,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        let range = || {
            let op = if lo_open { "<" } else { "<=" };
            format!(
                "{lo} {op} {sym} <= {hi}{}{unit}",
                if unit.is_empty() { "" } else { " " }
            )
        };
        let v: f64 = s
            .trim()
            .parse()
            .map_err(|_| format!("{s:?} is not a number (range {})", range()))?;
        let above_lo = if lo_open { v > lo } else { v >= lo };
        if !v.is_finite() || !above_lo || v > hi {
            return Err(format!("{s} is out of range {}", range()));
        }
        Ok(v)
    }
}

/// An integer `v` with `lo ≤ v ≤ hi`, converted to `T`.
pub fn int<T>(
    lo: u64,
    hi: u64,
    sym: &'static str,
    unit: &'static str,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static
where
    T: TryFrom<u64> + Clone + Send + Sync + 'static,
{
    move |s: &str| {
        let range = || {
            format!(
                "{lo} <= {sym} <= {hi}{}{unit}",
                if unit.is_empty() { "" } else { " " }
            )
        };
        let v: u64 = s
            .trim()
            .parse()
            .map_err(|_| format!("{s:?} is not a whole number in range {}", range()))?;
        if v < lo || v > hi {
            return Err(format!("{s} is out of range {}", range()));
        }
        T::try_from(v).map_err(|_| format!("{s} is out of range {}", range()))
    }
}

/// Seconds of a duration: `0 < S ≤ 86400` (one day, [`MAX_DURATION_S`]).
pub fn secs() -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    real(0.0, true, MAX_DURATION_S, "S", "s")
}

/// Seconds that may be zero: `0 ≤ S ≤ 86400`.
pub fn secs_or_zero() -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    real(0.0, false, MAX_DURATION_S, "S", "s")
}

/// Milliseconds: `lo ≤ MS ≤ hi`.
pub fn ms(
    lo: u64,
    hi: u64,
) -> impl Fn(&str) -> Result<u64, String> + Clone + Send + Sync + 'static {
    int(lo, hi, "MS", "ms")
}

/// A cycle rate in Hz: `1 ≤ HZ ≤ 10000` (the CANopen SYNC and the plant are not meant faster).
pub fn rate_hz<T>() -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static
where
    T: TryFrom<u64> + Clone + Send + Sync + 'static,
{
    int(1, 10_000, "HZ", "Hz")
}

/// A count of modules on a CANopen bus: `1 ≤ N ≤ 127` (node ids).
pub fn modules() -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync + 'static {
    int(1, 127, "N", "modules")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reals_refuse_non_finite_and_out_of_range() {
        let p = secs();
        assert_eq!(p("2.5"), Ok(2.5));
        assert_eq!(p("86400"), Ok(86400.0));
        for bad in [
            "nan", "NaN", "inf", "-inf", "1e300", "0", "-1", "86400.5", "x",
        ] {
            let e = p(bad).unwrap_err();
            assert!(e.contains("0 < S <= 86400 s"), "{bad}: {e}");
        }
    }

    #[test]
    fn integers_refuse_out_of_range() {
        let p = rate_hz::<u32>();
        assert_eq!(p("1000"), Ok(1000));
        for bad in [
            "0",
            "1000000000",
            "-1",
            "1.5",
            "nan",
            "18446744073709551616",
        ] {
            let e = p(bad).unwrap_err();
            assert!(e.contains("1 <= HZ <= 10000 Hz"), "{bad}: {e}");
        }
    }
}
