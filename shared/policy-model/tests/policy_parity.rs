//! The whole pipeline against the PyTorch reference (tools/reference/policy_reference.py):
//! images -> embeddings -> global conditioning -> 16 DDIM steps -> de-normalised chunk.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use policy_model::{DiffusionPolicy, PolicyConfig};

mod common;
use common::*;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The model input the reference computed: (frames / 255 - mean) / std, CHW, f32.
fn pixels(frames: &Tensor, cfg: &PolicyConfig) -> Tensor {
    let mean = Tensor::new(&cfg.image.mean, &Device::Cpu)
        .unwrap()
        .reshape((1, 3, 1, 1))
        .unwrap();
    let std = Tensor::new(&cfg.image.std, &Device::Cpu)
        .unwrap()
        .reshape((1, 3, 1, 1))
        .unwrap();
    (frames.to_dtype(DType::F32).unwrap() / 255.0)
        .unwrap()
        .broadcast_sub(&mean)
        .unwrap()
        .broadcast_div(&std)
        .unwrap()
}

fn check_case(dir: &Path, io: &str) -> DiffusionPolicy {
    let policy = DiffusionPolicy::load(dir, &Device::Cpu, DType::F32).expect("checkpoint loads");
    let io = load_fixture("policy", io);
    let cfg = policy.config().clone();
    let px = pixels(&io["frames"], &cfg);
    let emb = policy.encode_images(&px).unwrap();
    let emb = emb
        .reshape((cfg.obs_horizon, cfg.cameras.len(), cfg.vision.hidden_size))
        .unwrap();
    let e = max_abs_diff(&emb, &io["embeddings"]);
    eprintln!("{}: embeddings max abs difference {e:e}", dir.display());
    assert!(e < 1e-4, "embeddings differ by {e}");
    let gc = policy.global_cond(&emb, &io["state"]).unwrap();
    let e = max_abs_diff(&gc, &io["global_cond"]);
    assert!(e < 1e-4, "global conditioning differs by {e}");
    let actions = policy.sample(&emb, &io["state"], &io["noise"]).unwrap();
    assert_eq!(actions.dims(), [cfg.action_horizon, cfg.action_dim]);
    let e = max_abs_diff(&actions, &io["actions"]);
    eprintln!("{}: action chunk max abs difference {e:e}", dir.display());
    assert!(e < 1e-4, "action chunk differs by {e}");
    // `infer` is the same pipeline in one call.
    let again = policy.infer(&px, &io["state"], &io["noise"]).unwrap();
    assert_eq!(max_abs_diff(&again, &actions), 0.0);
    policy
}

#[test]
fn tiny_untrained_matches_pytorch() {
    let dir = repo().join("configs/policies/tiny-untrained");
    let policy = check_case(&dir, "tiny_io.safetensors");
    let expected = PolicyConfig {
        name: "tiny-untrained".into(),
        ..PolicyConfig::tiny()
    };
    assert_eq!(
        policy.config(),
        &expected,
        "the station's checkpoint is PolicyConfig::tiny()"
    );
    assert!(
        policy.model_id().starts_with("tiny-untrained@"),
        "{}",
        policy.model_id()
    );
}

#[test]
fn state_projection_and_separate_vision_file_match_pytorch() {
    let dir = repo().join("tools/reference/fixtures/policy/proj");
    let policy = check_case(&dir, "proj_io.safetensors");
    assert_eq!(policy.config().state_projection, Some(8));
    assert_eq!(
        policy.config().vision_weights.as_deref(),
        Some("clip.safetensors")
    );
}

#[test]
fn warm_up_reports_every_round() {
    let dir = repo().join("configs/policies/tiny-untrained");
    let policy = DiffusionPolicy::load(&dir, &Device::Cpu, DType::F32).unwrap();
    let warm = policy.warm_up(2).unwrap();
    assert_eq!(warm.timings.len(), 2);
    assert_eq!(warm.total_ns.len(), 2);
    for (t, ns) in warm.timings.iter().zip(&warm.total_ns) {
        assert_eq!(t.total().as_nanos() as u64, *ns);
        assert!(*ns > 0);
    }
}

#[test]
fn wrong_input_shapes_name_the_input() {
    let dir = repo().join("configs/policies/tiny-untrained");
    let policy = DiffusionPolicy::load(&dir, &Device::Cpu, DType::F32).unwrap();
    let io = load_fixture("policy", "tiny_io.safetensors");
    let emb = io["embeddings"].clone();
    let short_state = io["state"].narrow(1, 0, 24).unwrap();
    let err = policy
        .sample(&emb, &short_state, &io["noise"])
        .unwrap_err()
        .to_string();
    assert!(err.contains("state") && err.contains("25"), "{err}");
    let short_noise = io["noise"].narrow(1, 0, 47).unwrap();
    let err = policy
        .sample(&emb, &io["state"], &short_noise)
        .unwrap_err()
        .to_string();
    assert!(err.contains("noise") && err.contains("48"), "{err}");
    let one_cam = emb.narrow(1, 0, 1).unwrap();
    let err = policy
        .sample(&one_cam, &io["state"], &io["noise"])
        .unwrap_err()
        .to_string();
    assert!(err.contains("image_embeddings"), "{err}");
    let small = Tensor::zeros((1, 3, 32, 32), DType::F32, &Device::Cpu).unwrap();
    let err = policy.encode_images(&small).unwrap_err().to_string();
    assert!(err.contains("pixels") && err.contains("224"), "{err}");
}

#[test]
fn half_precision_weights_follow_f32() {
    // Weights and activations in f16/bf16 (norms and softmax in f32): the chunk stays near the
    // f32 reference. Measured 0.046 (f16) and 0.11 (bf16, 8 mantissa bits through 16 DDIM steps)
    // at most, on entries of range up to 1.6; a wrong weight or layout is off by about 1.
    let dir = repo().join("configs/policies/tiny-untrained");
    let io = load_fixture("policy", "tiny_io.safetensors");
    for (dtype, bound) in [(DType::F16, 0.1), (DType::BF16, 0.25)] {
        let policy = DiffusionPolicy::load(&dir, &Device::Cpu, dtype).unwrap();
        let px = pixels(&io["frames"], policy.config());
        let actions = policy.infer(&px, &io["state"], &io["noise"]).unwrap();
        assert_eq!(
            actions.dtype(),
            DType::F32,
            "chunks are de-normalised in f32"
        );
        let e = max_abs_diff(&actions, &io["actions"]);
        eprintln!("{dtype:?}: action chunk max abs difference {e:e}");
        assert!(e < bound, "{dtype:?} chunk differs by {e}");
    }
}
