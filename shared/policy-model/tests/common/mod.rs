//! What the fixture tests share: where the committed fixtures live and tensor comparisons.
// Each test binary uses a subset.
#![allow(dead_code)]

use candle_core::{DType, Device, Tensor};
use std::collections::HashMap;
use std::path::PathBuf;

/// `tools/reference/fixtures/<kind>` of the repository.
pub fn fixture_dir(kind: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tools/reference/fixtures")
        .join(kind)
}

/// One safetensors fixture. A missing fixture is a broken checkout: panicking with the path is
/// the useful failure.
pub fn load_fixture(kind: &str, name: &str) -> HashMap<String, Tensor> {
    let path = fixture_dir(kind).join(name);
    candle_core::safetensors::load(&path, &Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Largest absolute value, in f32.
pub fn max_abs(t: &Tensor) -> f32 {
    t.to_dtype(DType::F32)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

/// Largest absolute difference of two tensors of one shape, in f32.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let d = (a.to_dtype(DType::F32).unwrap() - b.to_dtype(DType::F32).unwrap()).unwrap();
    max_abs(&d)
}

pub mod lerobot;

/// `||a - b|| / ||b||` (Frobenius norms, accumulated in f64): the per-tensor relative error of
/// the gradient and optimizer tests.
pub fn relative_error(got: &Tensor, want: &Tensor) -> f64 {
    assert_eq!(got.dims(), want.dims());
    let flat = |t: &Tensor| -> Vec<f64> {
        t.to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap()
    };
    let (g, w) = (flat(got), flat(want));
    let diff: f64 = g.iter().zip(&w).map(|(a, b)| (a - b) * (a - b)).sum();
    let norm: f64 = w.iter().map(|b| b * b).sum();
    assert!(norm > 0.0, "relative error against an all-zero reference");
    (diff / norm).sqrt()
}
