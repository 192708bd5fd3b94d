//! Success rates with their uncertainty, and the failure modes counted.

use std::collections::BTreeMap;

/// The Wilson score interval of `successes` in `n` trials at 95 % (z = 1.96): unlike the normal
/// approximation it stays inside [0, 1] and is honest at 0 % and 100 % with few episodes.
pub fn wilson_95(successes: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * ((p * (1.0 - p) + z * z / (4.0 * n)) / n).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Episodes' outcomes, tallied.
#[derive(Debug, Clone, Default)]
pub struct Tally {
    pub episodes: usize,
    pub successes: usize,
    pub failures: BTreeMap<String, usize>,
}

impl Tally {
    pub fn add(&mut self, success: bool, failure: Option<&str>) {
        self.episodes += 1;
        if success {
            self.successes += 1;
        } else {
            *self
                .failures
                .entry(failure.unwrap_or("unknown").to_string())
                .or_default() += 1;
        }
    }

    pub fn rate(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.successes as f64 / self.episodes as f64
        }
    }

    /// `46/50 = 92.0 % (95 % CI 81.2-96.8 %); failures: no_grasp 3, misalignment 1`.
    pub fn summary(&self) -> String {
        let (lo, hi) = wilson_95(self.successes, self.episodes);
        let mut s = format!(
            "{}/{} = {:.1} % (95 % CI {:.1}-{:.1} %)",
            self.successes,
            self.episodes,
            100.0 * self.rate(),
            100.0 * lo,
            100.0 * hi
        );
        if !self.failures.is_empty() {
            let modes: Vec<String> = self
                .failures
                .iter()
                .map(|(m, n)| format!("{m} {n}"))
                .collect();
            s += &format!("; failures: {}", modes.join(", "));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wilson_interval_matches_its_textbook_values() {
        // Newcombe (1998), table I: 81/263 -> 0.2553-0.3662; 0/10 -> 0-0.2775.
        let (lo, hi) = wilson_95(81, 263);
        assert!(
            (lo - 0.2553).abs() < 5e-4 && (hi - 0.3662).abs() < 5e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_95(0, 10);
        assert!(lo.abs() < 1e-12 && (hi - 0.2775).abs() < 5e-4, "{lo} {hi}");
        let (lo, hi) = wilson_95(10, 10);
        assert!(
            (lo - 0.7225).abs() < 5e-4 && (hi - 1.0).abs() < 1e-12,
            "{lo} {hi}"
        );
    }

    #[test]
    fn a_tally_names_its_failures() {
        let mut t = Tally::default();
        t.add(true, None);
        t.add(false, Some("no_grasp"));
        t.add(false, Some("no_grasp"));
        t.add(true, None);
        assert_eq!(t.successes, 2);
        let s = t.summary();
        assert!(
            s.starts_with("2/4 = 50.0 %") && s.ends_with("failures: no_grasp 2"),
            "{s}"
        );
    }
}
