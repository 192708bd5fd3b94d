use hdrhistogram::Histogram;

/// A latency / jitter histogram in nanoseconds with 3 significant digits, sized once at creation.
/// `record` never allocates: values above the range are clamped to it and counted.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
    highest_ns: u64,
    clamped: u64,
}

impl LatencyHistogram {
    /// Values from 1 ns to `highest_ns` are kept with 0.1 % resolution.
    pub fn new(highest_ns: u64) -> Self {
        let highest_ns = highest_ns.max(2);
        // Bounds are valid by construction (1 < highest, 3 digits): a failure is a programming error.
        let mut hist =
            Histogram::new_with_bounds(1, highest_ns, 3).expect("valid histogram bounds");
        hist.auto(false);
        Self {
            hist,
            highest_ns,
            clamped: 0,
        }
    }

    pub fn record(&mut self, value_ns: u64) {
        let v = if value_ns > self.highest_ns {
            self.clamped += 1;
            self.highest_ns
        } else {
            value_ns.max(1)
        };
        // In range by the clamp above, and auto-resize is off: cannot fail or allocate.
        let _ = self.hist.record(v);
    }

    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// `q` in [0, 1]; 0 when empty.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.hist.is_empty() {
            0
        } else {
            self.hist.value_at_quantile(q)
        }
    }

    pub fn max_ns(&self) -> u64 {
        if self.hist.is_empty() {
            0
        } else {
            self.hist.max()
        }
    }

    pub fn min_ns(&self) -> u64 {
        if self.hist.is_empty() {
            0
        } else {
            self.hist.min()
        }
    }

    pub fn mean_ns(&self) -> f64 {
        self.hist.mean()
    }

    /// Values that were above the range and recorded as its top.
    pub fn clamped(&self) -> u64 {
        self.clamped
    }

    /// Counts of values at or below each bound, for plotting; allocates (use outside loops).
    pub fn count_between(&self, low_ns: u64, high_ns: u64) -> u64 {
        self.hist.count_between(low_ns, high_ns)
    }

    pub fn reset(&mut self) {
        self.hist.reset();
        self.clamped = 0;
    }

    pub fn add(&mut self, other: &LatencyHistogram) {
        // Same bounds are the only way these are built in one process; a mismatch clamps values.
        let _ = self.hist.add(&other.hist);
        self.clamped += other.clamped;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::new(1_000_000_000);
        for v in 1..=1000u64 {
            h.record(v * 1000);
        }
        assert_eq!(h.count(), 1000);
        let p50 = h.quantile_ns(0.5) as f64;
        assert!((p50 - 500_000.0).abs() / 500_000.0 < 0.002, "p50 {p50}");
        let p99 = h.quantile_ns(0.99) as f64;
        assert!((p99 - 990_000.0).abs() / 990_000.0 < 0.002, "p99 {p99}");
        assert!((h.max_ns() as f64 - 1_000_000.0).abs() < 1000.0);
    }

    #[test]
    fn out_of_range_values_are_clamped_and_counted() {
        let mut h = LatencyHistogram::new(1_000);
        h.record(5_000);
        h.record(0);
        assert_eq!(h.count(), 2);
        assert_eq!(h.clamped(), 1);
        assert!(h.max_ns() >= 1_000);
        h.reset();
        assert_eq!(h.count(), 0);
        assert_eq!(h.quantile_ns(0.5), 0);
    }
}
