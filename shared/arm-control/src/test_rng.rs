//! Seeded draws for property tests (SplitMix64 from `rand_xoshiro`), so a failure always
//! replays, with the hostile values a broken publisher sends.

use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;

pub struct TestRng(SplitMix64);

impl TestRng {
    pub fn new(seed: u64) -> Self {
        Self(SplitMix64::seed_from_u64(seed))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Mostly ordinary values, sometimes huge, NaN or infinite: what a broken publisher sends.
    pub fn hostile(&mut self, typical: f64) -> f64 {
        match self.next_u64() % 20 {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => f64::NEG_INFINITY,
            3 => self.uniform(-1e9, 1e9),
            4 => 0.0,
            _ => self.uniform(-typical, typical),
        }
    }
}
