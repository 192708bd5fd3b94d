//! Percentiles of repeated timings, and how far two outputs are apart.

use serde::Serialize;

/// p50 / p90 / max of one timed case (nearest-rank percentiles, warm-up excluded).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub n: usize,
    pub p50_ms: f64,
    pub p90_ms: f64,
    pub max_ms: f64,
}

impl Summary {
    /// `None` for an empty sample.
    pub fn of(samples_ns: &[u64]) -> Option<Self> {
        if samples_ns.is_empty() {
            return None;
        }
        let mut s = samples_ns.to_vec();
        s.sort_unstable();
        let ms = |ns: u64| ns as f64 / 1e6;
        Some(Self {
            n: s.len(),
            p50_ms: ms(nearest_rank(&s, 0.5)),
            p90_ms: ms(nearest_rank(&s, 0.9)),
            max_ms: ms(s[s.len() - 1]),
        })
    }
}

/// The smallest value with at least fraction `p` of the (sorted, non-empty) sample at or below it.
fn nearest_rank(sorted: &[u64], p: f64) -> u64 {
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Largest element-wise difference of two outputs, with the reference's scale beside it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Agreement {
    pub max_abs_diff: f64,
    /// max |reference|, so the difference can be read relative to the values.
    pub max_abs_ref: f64,
    pub elements: usize,
}

impl Agreement {
    /// Errors on a length mismatch; NaN anywhere makes the difference NaN (never "agrees").
    pub fn of(ours: &[f32], reference: &[f32]) -> Result<Self, String> {
        if ours.len() != reference.len() {
            return Err(format!(
                "{} values against the reference's {}",
                ours.len(),
                reference.len()
            ));
        }
        let mut max_abs_diff = 0f64;
        let mut max_abs_ref = 0f64;
        let mut nan = false;
        for (&a, &b) in ours.iter().zip(reference) {
            let d = (a as f64 - b as f64).abs();
            // f64::max ignores NaN: keep it visible instead.
            nan |= d.is_nan();
            max_abs_diff = max_abs_diff.max(d);
            max_abs_ref = max_abs_ref.max((b as f64).abs());
        }
        if nan {
            max_abs_diff = f64::NAN;
        }
        Ok(Self {
            max_abs_diff,
            max_abs_ref,
            elements: ours.len(),
        })
    }

    /// Difference relative to the reference's largest magnitude (at least 1).
    pub fn relative(&self) -> f64 {
        self.max_abs_diff / self.max_abs_ref.max(1.0)
    }

    pub fn within(&self, tolerance: f64) -> bool {
        self.relative() <= tolerance
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        // 1..=10 ms, shuffled: p50 = 5th value, p90 = 9th, max = 10th.
        let ns: Vec<u64> = [7, 3, 10, 1, 9, 2, 8, 4, 6, 5]
            .iter()
            .map(|v| v * 1_000_000)
            .collect();
        let s = Summary::of(&ns).unwrap();
        assert_eq!((s.n, s.p50_ms, s.p90_ms, s.max_ms), (10, 5.0, 9.0, 10.0));
        let one = Summary::of(&[2_500_000]).unwrap();
        assert_eq!((one.p50_ms, one.p90_ms, one.max_ms), (2.5, 2.5, 2.5));
        assert!(Summary::of(&[]).is_none());
    }

    #[test]
    fn agreement_measures_largest_difference() {
        let a = Agreement::of(&[1.0, -2.0, 3.0], &[1.0, -2.5, 3.1]).unwrap();
        assert!((a.max_abs_diff - 0.5).abs() < 1e-6);
        assert!((a.max_abs_ref - 3.1).abs() < 1e-6);
        assert!(a.within(0.2) && !a.within(0.1));
        assert!(Agreement::of(&[1.0], &[1.0, 2.0]).is_err());
        let nan = Agreement::of(&[f32::NAN, 0.0], &[0.0, 0.0]).unwrap();
        assert!(!nan.within(1.0));
    }
}
