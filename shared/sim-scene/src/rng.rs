//! The sim's seeded draws: SplitMix64 (`rand_xoshiro`, a fixed stream on every machine), so a
//! seed gives the same scene everywhere, with the few distributions the scenes use.

use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;

#[derive(Debug, Clone)]
pub struct Rng(SplitMix64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(SplitMix64::seed_from_u64(seed))
    }

    /// An independent stream `stream` of `seed` (the seed and the stream id mixed through one
    /// SplitMix64 output), so that adding draws to one stream never shifts another's.
    pub fn stream(seed: u64, stream: u64) -> Self {
        Rng::new(Rng::new(seed ^ stream.rotate_left(32)).next_u64())
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [-half, half).
    pub fn symmetric(&mut self, half: f64) -> f64 {
        (2.0 * self.unit() - 1.0) * half
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_in_range() {
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        for _ in 0..1000 {
            let x = a.unit();
            assert_eq!(x, b.unit());
            assert!((0.0..1.0).contains(&x));
        }
        assert_ne!(Rng::new(1).next_u64(), Rng::new(2).next_u64());
        assert_ne!(Rng::stream(1, 9).next_u64(), Rng::new(1).next_u64());
        assert_eq!(Rng::stream(1, 9).next_u64(), Rng::stream(1, 9).next_u64());
    }
}
