//! The candle UNet against lerobot's `DiffusionConditionalUnet1d` (tools/reference/unet_reference.py
//! fixtures, whose weights carry lerobot's names).

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use policy_model::unet::{ConditionalUnet1d, UnetConfig, expected_tensors};

mod common;
use common::lerobot::unet_name;
use common::*;

struct Case {
    cfg: UnetConfig,
    action_dim: usize,
    global_cond_dim: usize,
    timesteps: Vec<usize>,
    tensors: Vec<(String, Vec<usize>)>,
    weights: HashMap<String, Tensor>,
    io: HashMap<String, Tensor>,
}

fn case(name: &str) -> Case {
    let dir = fixture_dir("unet");
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(format!("{name}.json"))).expect("fixture json"),
    )
    .expect("json");
    let usizes = |v: &serde_json::Value| -> Vec<usize> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_u64().expect("int") as usize)
            .collect()
    };
    let cfg = UnetConfig {
        down_dims: usizes(&meta["down_dims"]),
        kernel_size: meta["kernel_size"].as_u64().expect("kernel_size") as usize,
        n_groups: meta["n_groups"].as_u64().expect("n_groups") as usize,
        diffusion_step_embed_dim: meta["diffusion_step_embed_dim"].as_u64().expect("dsed") as usize,
    };
    let tensors = meta["tensors"]
        .as_object()
        .expect("tensors")
        .iter()
        .map(|(k, v)| (unet_name(k), usizes(v)))
        .collect();
    let load = |f: String| {
        candle_core::safetensors::load(dir.join(f), &Device::Cpu).expect("fixture safetensors")
    };
    Case {
        cfg,
        action_dim: meta["action_dim"].as_u64().expect("action_dim") as usize,
        global_cond_dim: meta["global_cond_dim"].as_u64().expect("gdim") as usize,
        timesteps: usizes(&meta["timesteps"]),
        tensors,
        weights: load(format!("{name}_weights.safetensors"))
            .into_iter()
            .map(|(k, v)| (unet_name(&k), v))
            .collect(),
        io: load(format!("{name}_io.safetensors")),
    }
}

fn build(c: &Case, dtype: DType) -> ConditionalUnet1d {
    let vb = VarBuilder::from_tensors(c.weights.clone(), dtype, &Device::Cpu);
    ConditionalUnet1d::new(vb, &c.cfg, c.action_dim, c.global_cond_dim).expect("build UNet")
}

fn check_outputs(name: &str) {
    let c = case(name);
    let unet = build(&c, DType::F32);
    let cond = unet.prepare(&c.io["global_cond"]).unwrap();
    for &t in &c.timesteps {
        let out = unet.forward(&c.io["sample"], t, &cond).unwrap();
        let want = &c.io[&format!("out_t{t}")];
        let d = max_abs_diff(&out, want);
        assert!(
            max_abs(want) > 0.05,
            "{name} t={t}: reference output is trivially small"
        );
        assert!(d < 1e-4, "{name} t={t}: max abs diff {d}");
    }
}

#[test]
fn tiny_matches_pytorch_at_three_timesteps() {
    check_outputs("tiny");
}

#[test]
fn three_level_matches_pytorch_at_three_timesteps() {
    check_outputs("three_level");
}

#[test]
fn timesteps_give_different_outputs() {
    let c = case("tiny");
    let unet = build(&c, DType::F32);
    let cond = unet.prepare(&c.io["global_cond"]).unwrap();
    let a = unet.forward(&c.io["sample"], 0, &cond).unwrap();
    let b = unet.forward(&c.io["sample"], 99, &cond).unwrap();
    assert!(max_abs_diff(&a, &b) > 1e-3);
}

#[test]
fn tiny_config_is_the_fixture_config() {
    assert_eq!(case("tiny").cfg, UnetConfig::tiny());
    let m = UnetConfig::mimic_one();
    assert_eq!(m.down_dims, vec![256, 512, 1024]);
    assert_eq!(
        (m.kernel_size, m.n_groups, m.diffusion_step_embed_dim),
        (5, 8, 128)
    );
}

#[test]
fn expected_tensors_are_the_state_dict() {
    for name in ["tiny", "three_level"] {
        let c = case(name);
        let mut got = expected_tensors(&c.cfg, c.action_dim, c.global_cond_dim);
        let mut want = c.tensors.clone();
        got.sort();
        want.sort();
        assert_eq!(got, want, "{name}");
    }
}

#[test]
fn mimic_one_parameter_count() {
    // Counts of the PyTorch reference module. docs/architecture.md section 9's 107.78 M is the UNet
    // with 512-d image embeddings; with the 768-d pooled CLIP output the conditioning grows.
    let count = |g: usize| -> usize {
        expected_tensors(&UnetConfig::mimic_one(), 25, g)
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    };
    assert_eq!(count(2 * (3 * 512 + 25)), 107_779_225);
    assert_eq!(count(2 * (3 * 768 + 25)), 129_799_321);
}

#[test]
fn missing_tensor_is_an_error_naming_it() {
    let c = case("tiny");
    let mut w = c.weights.clone();
    w.remove("mid_modules.1.cond_encoder.1.weight");
    let vb = VarBuilder::from_tensors(w, DType::F32, &Device::Cpu);
    let err = ConditionalUnet1d::new(vb, &c.cfg, c.action_dim, c.global_cond_dim)
        .err()
        .expect("must fail");
    assert!(
        err.to_string()
            .contains("mid_modules.1.cond_encoder.1.weight"),
        "{err}"
    );
}

#[test]
fn wrong_inputs_are_rejected() {
    let c = case("tiny");
    let unet = build(&c, DType::F32);
    let cond = unet.prepare(&c.io["global_cond"]).unwrap();
    let bad_horizon = Tensor::zeros((2, 15, c.action_dim), DType::F32, &Device::Cpu).unwrap();
    assert!(unet.forward(&bad_horizon, 0, &cond).is_err());
    let bad_dim = Tensor::zeros((2, 16, c.action_dim + 1), DType::F32, &Device::Cpu).unwrap();
    assert!(unet.forward(&bad_dim, 0, &cond).is_err());
    let bad_batch = Tensor::zeros((1, 16, c.action_dim), DType::F32, &Device::Cpu).unwrap();
    assert!(unet.forward(&bad_batch, 0, &cond).is_err());
    let bad_cond = Tensor::zeros((2, c.global_cond_dim + 1), DType::F32, &Device::Cpu).unwrap();
    assert!(unet.prepare(&bad_cond).is_err());
}

/// Half-precision weights and activations (the fused kernels still compute in f32): the output
/// must stay within 3 % of the output's largest magnitude.
fn check_half(dtype: DType) {
    let c = case("tiny");
    let unet = build(&c, dtype);
    assert_eq!(unet.dtype(), dtype);
    let cond = unet
        .prepare(&c.io["global_cond"].to_dtype(dtype).unwrap())
        .unwrap();
    for &t in &c.timesteps {
        let out = unet.forward(&c.io["sample"], t, &cond).unwrap();
        assert_eq!(out.dtype(), dtype);
        let want = &c.io[&format!("out_t{t}")];
        let d = max_abs_diff(&out, want);
        let scale = max_abs(want);
        assert!(
            d < 0.03 * scale,
            "{dtype:?} t={t}: max abs diff {d}, output scale {scale}"
        );
    }
}

#[test]
fn bf16_forward_is_close() {
    check_half(DType::BF16);
}

#[test]
fn f16_forward_is_close() {
    check_half(DType::F16);
}

#[test]
fn config_serde_round_trip_and_defaults() {
    let c = UnetConfig::tiny();
    let back: UnetConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
    assert_eq!(back, c);
    let partial: UnetConfig = serde_json::from_str(r#"{"down_dims": [32, 64]}"#).unwrap();
    assert_eq!(partial, UnetConfig::tiny());
}
