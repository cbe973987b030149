//! Fixed-bucket histogram for per-cycle figures: recording allocates nothing.

/// Values `0..buckets*unit` in buckets of `unit`; larger ones count in an overflow bucket.
/// The exact maximum is kept; a percentile is the largest value its bucket can hold, capped at
/// the maximum (exact for `unit` 1, at most `unit − 1` high otherwise).
#[derive(Clone, Debug)]
pub struct Histogram {
    unit: u64,
    counts: Vec<u64>,
    overflow: u64,
    total: u64,
    max: u64,
}

impl Histogram {
    /// `buckets` buckets of `unit` each (allocated here, once).
    pub fn new(unit: u64, buckets: usize) -> Histogram {
        Histogram {
            unit: unit.max(1),
            counts: vec![0; buckets.max(1)],
            overflow: 0,
            total: 0,
            max: 0,
        }
    }

    /// Records one value.
    pub fn record(&mut self, v: u64) {
        let b = (v / self.unit) as usize;
        match self.counts.get_mut(b) {
            Some(c) => *c += 1,
            None => self.overflow += 1,
        }
        self.total += 1;
        self.max = self.max.max(v);
    }

    /// Number of values recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// Largest value recorded (0 if none).
    pub fn max(&self) -> u64 {
        self.max
    }

    /// The `p`-quantile (0 < p ≤ 1): the largest value of its bucket, capped at the maximum;
    /// values in the overflow bucket report the maximum. 0 if nothing was recorded.
    pub fn quantile(&self, p: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let rank = ((p * self.total as f64).ceil() as u64).clamp(1, self.total);
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return ((i as u64 + 1) * self.unit - 1).min(self.max);
            }
        }
        self.max
    }
}

/// Serializers of quantile arrays as JSON objects with named fields (`{"p50":…,"p99":…}`), so the
/// summaries on stdout say which figure is which; the Rust fields stay arrays.
pub mod named {
    use serde::Serializer;
    use serde::ser::SerializeMap;

    fn map<S: Serializer, T: serde::Serialize>(
        s: S,
        names: &[&str],
        values: &[T],
    ) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(names.len()))?;
        for (n, v) in names.iter().zip(values) {
            m.serialize_entry(n, v)?;
        }
        m.end()
    }

    /// `[p50, p99, p99.9, max]` → `{"p50","p99","p999","max"}`.
    pub fn p50_p99_p999_max<S: Serializer, T: serde::Serialize>(
        v: &[T; 4],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        map(s, &["p50", "p99", "p999", "max"], v)
    }

    /// `[p50, p99, max]` → `{"p50","p99","max"}`.
    pub fn p50_p99_max<S: Serializer, T: serde::Serialize>(
        v: &[T; 3],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        map(s, &["p50", "p99", "max"], v)
    }

    /// `[p50, p99]` → `{"p50","p99"}`.
    pub fn p50_p99<S: Serializer, T: serde::Serialize>(
        v: &[T; 2],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        map(s, &["p50", "p99"], v)
    }
}

#[cfg(test)]
mod tests {
    #[derive(serde::Serialize)]
    struct Figures {
        #[serde(serialize_with = "super::named::p50_p99_p999_max")]
        a_us: [f64; 4],
        #[serde(serialize_with = "super::named::p50_p99")]
        b_ns: [u64; 2],
    }

    #[test]
    fn quantiles_serialize_with_names() {
        let j = serde_json::to_value(Figures {
            a_us: [1.5, 2.5, 3.5, 4.5],
            b_ns: [7, 9],
        })
        .unwrap();
        assert_eq!(
            j,
            serde_json::json!({
                "a_us": {"p50": 1.5, "p99": 2.5, "p999": 3.5, "max": 4.5},
                "b_ns": {"p50": 7, "p99": 9}
            })
        );
    }

    use super::*;

    #[test]
    fn quantiles_of_a_known_set() {
        let mut h = Histogram::new(1, 100);
        for v in 1..=100 {
            h.record(v);
        }
        assert_eq!(h.count(), 100);
        assert_eq!(h.quantile(0.5), 50);
        assert_eq!(h.quantile(0.99), 99);
        assert_eq!(h.max(), 100);
        assert_eq!(h.quantile(1.0), 100); // 100 is in the overflow bucket → max
    }

    #[test]
    fn bucket_resolution_and_empty() {
        let mut h = Histogram::new(10, 10);
        assert_eq!(h.quantile(0.5), 0);
        h.record(3);
        h.record(17);
        h.record(5000);
        assert_eq!(h.quantile(0.33), 9); // largest value of 3's bucket [0, 10)
        assert_eq!(h.quantile(0.5), 19); // largest value of 17's bucket [10, 20)
        assert_eq!(h.quantile(1.0), 5000); // overflow → exact max
    }
}
