//! `write_random`: reproducible untrained checkpoints that load, validate and run.

use std::path::PathBuf;

use candle_core::{DType, Device};
use policy_model::checkpoint::{self, expected_tensors};
use policy_model::{Checkpoint, DiffusionPolicy, NormalizationStats, PolicyConfig, write_random};

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("policy-random-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn random_tiny_checkpoint_loads_and_runs() {
    let d = TempDir::new("tiny");
    let cfg = PolicyConfig::tiny();
    write_random(&d.0, &cfg, 7).unwrap();
    let policy = DiffusionPolicy::load(&d.0, &Device::Cpu, DType::F32).unwrap();
    assert_eq!(policy.config(), &cfg);
    assert_eq!(
        policy.normalizer().stats(),
        &NormalizationStats::station_default()
    );
    assert_eq!(policy.parameter_count(), checkpoint::parameter_count(&cfg));
    policy.warm_up(1).unwrap();
}

#[test]
fn same_seed_same_weights_other_seed_other_weights() {
    let (a, b, c) = (TempDir::new("a"), TempDir::new("b"), TempDir::new("c"));
    let cfg = PolicyConfig::tiny();
    write_random(&a.0, &cfg, 1).unwrap();
    write_random(&b.0, &cfg, 1).unwrap();
    write_random(&c.0, &cfg, 2).unwrap();
    let read = |d: &TempDir| std::fs::read(d.0.join("model.safetensors")).unwrap();
    assert_eq!(read(&a), read(&b));
    assert_ne!(read(&a), read(&c));
    let id = |d: &TempDir| Checkpoint::open(&d.0).unwrap().weights_hash().unwrap();
    assert_eq!(id(&a), id(&b));
    assert_ne!(id(&a), id(&c));
}

#[test]
fn init_follows_torch_defaults() {
    let d = TempDir::new("init");
    let cfg = PolicyConfig::tiny();
    write_random(&d.0, &cfg, 3).unwrap();
    let ts = candle_core::safetensors::load(d.0.join("model.safetensors"), &Device::Cpu).unwrap();
    let values = |n: &str| ts[n].flatten_all().unwrap().to_vec1::<f32>().unwrap();
    // LayerNorm/GroupNorm at identity.
    assert!(
        values("vision_model.post_layernorm.weight")
            .iter()
            .all(|&x| x == 1.0)
    );
    assert!(
        values("vision_model.post_layernorm.bias")
            .iter()
            .all(|&x| x == 0.0)
    );
    // A Linear(64, 128): uniform within 1/sqrt(64), and not degenerate.
    let w = values("vision_model.encoder.layers.0.mlp.fc1.weight");
    let bound = 1.0 / 8.0;
    assert!(w.iter().all(|x| x.abs() <= bound));
    let max = w.iter().fold(0f32, |m, x| m.max(x.abs()));
    assert!(max > 0.9 * bound, "values fill the range, max {max}");
    let mean = w.iter().sum::<f32>() / w.len() as f32;
    assert!(mean.abs() < 0.01, "mean {mean}");
    // Its bias shares the bound.
    let b = values("vision_model.encoder.layers.0.mlp.fc1.bias");
    assert!(b.iter().all(|x| x.abs() <= bound) && b.iter().any(|&x| x != 0.0));
}

#[test]
fn projection_and_separate_vision_file() {
    let d = TempDir::new("proj");
    let cfg = PolicyConfig {
        state_projection: Some(16),
        vision_weights: Some("clip.safetensors".into()),
        ..PolicyConfig::tiny()
    };
    write_random(&d.0, &cfg, 5).unwrap();
    assert!(d.0.join("clip.safetensors").is_file());
    let ts = candle_core::safetensors::load(d.0.join("model.safetensors"), &Device::Cpu).unwrap();
    assert!(ts.keys().all(|k| !k.starts_with("vision_model.")));
    assert_eq!(ts["state_proj.weight"].dims(), [16, 25]);
    assert_eq!(ts.len(), expected_tensors(&cfg).len());
    let policy = DiffusionPolicy::load(&d.0, &Device::Cpu, DType::F32).unwrap();
    assert_eq!(policy.config().global_cond_dim(), 2 * (3 * 64 + 16));
    policy.warm_up(1).unwrap();
}

#[test]
fn invalid_config_is_not_written() {
    let d = TempDir::new("invalid");
    let cfg = PolicyConfig {
        action_dim: 7,
        ..PolicyConfig::tiny()
    };
    let err = write_random(&d.0, &cfg, 0).unwrap_err().to_string();
    assert!(err.contains("action_dim"), "{err}");
    assert!(!d.0.exists());
}
