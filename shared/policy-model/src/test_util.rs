//! What the kernels' unit tests share: seeded inputs and the largest difference of two tensors.

use candle_core::{Device, Tensor};
use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;

/// Uniform in [-2, 2) from SplitMix64, the workspace's seeded draws.
pub(crate) fn rand(shape: &[usize], seed: u64) -> Tensor {
    let n: usize = shape.iter().product();
    let mut rng = SplitMix64::seed_from_u64(seed);
    let v: Vec<f32> = (0..n)
        .map(|_| ((rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0)
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// The largest absolute elementwise difference of two tensors of one shape.
pub(crate) fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap()
}
