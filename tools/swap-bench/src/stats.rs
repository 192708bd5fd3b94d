//! Percentiles of recorded samples.

/// p50 / p99 / max of a set of samples, in the samples' unit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Summary {
    pub count: usize,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// Nearest-rank percentile (`q` in 0..=1) of sorted samples; None when empty.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

pub fn summarize(samples: &[f64]) -> Summary {
    let mut sorted: Vec<f64> = samples.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    Summary {
        count: sorted.len(),
        p50: percentile(&sorted, 0.50).unwrap_or(f64::NAN),
        p99: percentile(&sorted, 0.99).unwrap_or(f64::NAN),
        max: sorted.last().copied().unwrap_or(f64::NAN),
    }
}

impl Summary {
    pub fn json(&self) -> serde_json::Value {
        let num = |v: f64| {
            if v.is_finite() {
                serde_json::json!(v)
            } else {
                serde_json::Value::Null
            }
        };
        serde_json::json!({ "count": self.count, "p50": num(self.p50), "p99": num(self.p99), "max": num(self.max) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let s = summarize(&v);
        assert_eq!(s.count, 100);
        assert_eq!(s.p50, 50.0);
        assert_eq!(s.p99, 99.0);
        assert_eq!(s.max, 100.0);
        // Small sets: p99 is the largest sample, p50 the lower middle.
        let s = summarize(&[3.0, 1.0, 2.0, 4.0]);
        assert_eq!((s.p50, s.p99, s.max), (2.0, 4.0, 4.0));
        assert_eq!(percentile(&[7.0], 0.0), Some(7.0));
    }

    #[test]
    fn empty_and_non_finite_samples() {
        let s = summarize(&[]);
        assert_eq!(s.count, 0);
        assert!(s.p50.is_nan() && s.max.is_nan());
        assert_eq!(s.json()["p50"], serde_json::Value::Null);
        let s = summarize(&[f64::NAN, 5.0]);
        assert_eq!((s.count, s.max), (1, 5.0));
    }
}
