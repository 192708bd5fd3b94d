//! The statistics lerobot normalises with (`meta/stats.json`, and per episode in the episodes
//! table): min, max, mean, std, count and the quantiles q01, q10, q50, q90, q99 of every
//! feature. Computed exactly (lerobot estimates its quantiles from histograms): numpy's default
//! linear interpolation between order statistics, population std.

use serde_json::{Value, json};

pub const QUANTILES: [(f64, &str); 5] = [
    (0.01, "q01"),
    (0.10, "q10"),
    (0.50, "q50"),
    (0.90, "q90"),
    (0.99, "q99"),
];

/// One vector feature's values, row by row.
#[derive(Debug, Clone, Default)]
pub struct VectorStats {
    width: usize,
    /// Column-major: every row's value of entry 0, then entry 1, ...
    columns: Vec<Vec<f64>>,
}

impl VectorStats {
    pub fn new(width: usize) -> Self {
        Self {
            width,
            columns: vec![Vec::new(); width],
        }
    }

    pub fn push(&mut self, row: &[f64]) {
        debug_assert_eq!(row.len(), self.width);
        for (c, v) in self.columns.iter_mut().zip(row) {
            c.push(*v);
        }
    }

    pub fn extend(&mut self, other: &VectorStats) {
        for (c, o) in self.columns.iter_mut().zip(&other.columns) {
            c.extend_from_slice(o);
        }
    }

    pub fn count(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// Every statistic but the count, by lerobot's key, one number per entry.
    pub fn summary(&self) -> Vec<(&'static str, Vec<f64>)> {
        let per: Vec<Summary> = self.columns.iter().map(|c| Summary::of(c)).collect();
        let field = |f: &dyn Fn(&Summary) -> f64| per.iter().map(f).collect::<Vec<_>>();
        let mut out = vec![
            ("min", field(&|s| s.min)),
            ("max", field(&|s| s.max)),
            ("mean", field(&|s| s.mean)),
            ("std", field(&|s| s.std)),
        ];
        for (i, (_, key)) in QUANTILES.iter().enumerate() {
            out.push((key, field(&|s| s.quantiles[i])));
        }
        out
    }

    /// `{min: [..], max: [..], ..., count: [n]}`, one number per entry.
    pub fn to_json(&self) -> Value {
        let mut out = json!({ "count": [self.count()] });
        for (key, values) in self.summary() {
            out[key] = Value::from(values);
        }
        out
    }
}

#[derive(Debug, Clone, Copy)]
struct Summary {
    min: f64,
    max: f64,
    mean: f64,
    std: f64,
    quantiles: [f64; 5],
}

impl Summary {
    fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self {
                min: 0.0,
                max: 0.0,
                mean: 0.0,
                std: 0.0,
                quantiles: [0.0; 5],
            };
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len() as f64;
        let mean = sorted.iter().sum::<f64>() / n;
        let var = sorted.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        let mut quantiles = [0.0; 5];
        for (q, (p, _)) in quantiles.iter_mut().zip(QUANTILES) {
            *q = quantile_sorted(&sorted, p);
        }
        Self {
            min: sorted[0],
            max: sorted[sorted.len() - 1],
            mean,
            std: var.sqrt(),
            quantiles,
        }
    }
}

/// numpy's default (`linear`) quantile of sorted values.
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    let pos = p * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// A camera's pixel statistics per channel, in [0, 1] as lerobot normalises images, each stat
/// of shape [3, 1, 1]. Pixels are bytes, so a 256-bin histogram per channel is exact.
#[derive(Debug, Clone)]
pub struct ImageStats {
    histograms: [[u64; 256]; 3],
    frames: u64,
}

impl Default for ImageStats {
    fn default() -> Self {
        Self {
            histograms: [[0; 256]; 3],
            frames: 0,
        }
    }
}

impl ImageStats {
    /// One RGB8 frame (rows packed, no padding).
    pub fn push_rgb(&mut self, rgb: &[u8]) {
        for px in rgb.chunks_exact(3) {
            self.histograms[0][px[0] as usize] += 1;
            self.histograms[1][px[1] as usize] += 1;
            self.histograms[2][px[2] as usize] += 1;
        }
        self.frames += 1;
    }

    pub fn extend(&mut self, other: &ImageStats) {
        for (h, o) in self.histograms.iter_mut().zip(&other.histograms) {
            for (a, b) in h.iter_mut().zip(o) {
                *a += b;
            }
        }
        self.frames += other.frames;
    }

    pub fn to_json(&self) -> Value {
        let per: Vec<Summary> = self.histograms.iter().map(histogram_summary).collect();
        let field = |f: fn(&Summary) -> f64| {
            Value::from(
                per.iter()
                    .map(|s| json!([[f(s)]]))
                    .collect::<Vec<Value>>(),
            )
        };
        let mut out = json!({
            "min": field(|s| s.min),
            "max": field(|s| s.max),
            "mean": field(|s| s.mean),
            "std": field(|s| s.std),
            "count": [self.frames],
        });
        for (i, (_, key)) in QUANTILES.iter().enumerate() {
            out[*key] = Value::from(
                per.iter()
                    .map(|s| json!([[s.quantiles[i]]]))
                    .collect::<Vec<Value>>(),
            );
        }
        out
    }
}

fn histogram_summary(h: &[u64; 256]) -> Summary {
    let n: u64 = h.iter().sum();
    if n == 0 {
        return Summary::of(&[]);
    }
    let scale = 1.0 / 255.0;
    let mean = h.iter().enumerate().map(|(v, c)| v as f64 * *c as f64).sum::<f64>() / n as f64;
    let var = h
        .iter()
        .enumerate()
        .map(|(v, c)| (v as f64 - mean).powi(2) * *c as f64)
        .sum::<f64>()
        / n as f64;
    // The value of the k-th smallest pixel (0-based).
    let order = |k: u64| -> f64 {
        let mut seen = 0;
        for (v, c) in h.iter().enumerate() {
            seen += c;
            if seen > k {
                return v as f64;
            }
        }
        255.0
    };
    let mut quantiles = [0.0; 5];
    for (q, (p, _)) in quantiles.iter_mut().zip(QUANTILES) {
        let pos = p * (n - 1) as f64;
        let lo = pos.floor() as u64;
        let (a, b) = (order(lo), order(pos.ceil() as u64));
        *q = (a + (b - a) * (pos - lo as f64)) * scale;
    }
    Summary {
        min: order(0) * scale,
        max: order(n - 1) * scale,
        mean: mean * scale,
        std: var.sqrt() * scale,
        quantiles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_as_numpy() {
        // numpy.quantile([1, 2, 3, 4], [0.01, 0.1, 0.5, 0.9, 0.99]) = 1.03, 1.3, 2.5, 3.7, 3.97
        let mut s = VectorStats::new(1);
        for v in [3.0, 1.0, 4.0, 2.0] {
            s.push(&[v]);
        }
        let j = s.to_json();
        let q: Vec<f64> = ["q01", "q10", "q50", "q90", "q99"]
            .iter()
            .map(|k| j[*k][0].as_f64().unwrap())
            .collect();
        for (a, b) in q.iter().zip([1.03, 1.3, 2.5, 3.7, 3.97]) {
            assert!((a - b).abs() < 1e-12, "{q:?}");
        }
        assert_eq!(j["mean"][0].as_f64().unwrap(), 2.5);
        assert!((j["std"][0].as_f64().unwrap() - 1.25f64.sqrt()).abs() < 1e-12);
        assert_eq!(j["count"][0].as_u64().unwrap(), 4);
    }

    #[test]
    fn image_histogram_equals_sorting_the_pixels() {
        let rgb: Vec<u8> = (0..300u32).map(|i| ((i * 37) % 256) as u8).collect();
        let mut s = ImageStats::default();
        s.push_rgb(&rgb);
        let j = s.to_json();
        for ch in 0..3 {
            let mut v: Vec<f64> = rgb.iter().skip(ch).step_by(3).map(|&b| b as f64 / 255.0).collect();
            v.sort_by(f64::total_cmp);
            for (p, key) in QUANTILES {
                let got = j[key][ch][0][0].as_f64().unwrap();
                assert!((got - quantile_sorted(&v, p)).abs() < 1e-12, "{key} channel {ch}");
            }
            assert_eq!(j["min"][ch][0][0].as_f64().unwrap(), v[0]);
        }
    }
}
