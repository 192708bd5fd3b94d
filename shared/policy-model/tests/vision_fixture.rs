//! The vision encoder against transformers' CLIPVisionModel (fixtures of
//! tools/reference/clip_reference.py: a tiny random tower, VisionConfig::tiny()).

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use policy_model::vision::{VisionActivation, VisionConfig, VisionEncoder, expected_tensors};

mod common;
use common::*;

/// The batch the reference embedded: [a@224, b@224, small@224].
fn pixels() -> Tensor {
    let pre = load_fixture("clip", "preprocessed.safetensors");
    let imgs: Vec<&Tensor> = ["a_224x224@224", "b_224x224@224", "small_160x120@224"]
        .iter()
        .map(|k| &pre[*k])
        .collect();
    Tensor::stack(&imgs, 0).unwrap()
}

fn encoder(
    weights: HashMap<String, Tensor>,
    cfg: &VisionConfig,
    dtype: DType,
) -> candle_core::Result<VisionEncoder> {
    VisionEncoder::new(VarBuilder::from_tensors(weights, dtype, &Device::Cpu), cfg)
}

#[test]
fn pooled_embedding_matches_transformers_in_f32() {
    let expected = load_fixture("clip", "embeddings.safetensors");
    for (act, key) in [
        (VisionActivation::QuickGelu, "pooled_quick_gelu"),
        (VisionActivation::Gelu, "pooled_gelu"),
    ] {
        let cfg = VisionConfig {
            hidden_act: act,
            ..VisionConfig::tiny()
        };
        let enc = encoder(
            load_fixture("clip", "weights.safetensors"),
            &cfg,
            DType::F32,
        )
        .unwrap();
        let got = enc.forward(&pixels()).unwrap();
        assert_eq!(got.dims(), &[3, 64]);
        assert_eq!(got.dtype(), DType::F32);
        let err = max_abs_diff(&got, &expected[key]);
        assert!(err < 1e-4, "{key}: max abs error {err}");
    }
    // The two activations really give different embeddings (the test above can tell them apart).
    assert!(max_abs_diff(&expected["pooled_quick_gelu"], &expected["pooled_gelu"]) > 1e-3);
}

#[test]
fn one_image_equals_its_row_of_the_batch() {
    let enc = encoder(
        load_fixture("clip", "weights.safetensors"),
        &VisionConfig::tiny(),
        DType::F32,
    )
    .unwrap();
    let batch = enc.forward(&pixels()).unwrap();
    let single = enc.forward(&pixels().narrow(0, 2, 1).unwrap()).unwrap();
    assert!(max_abs_diff(&single, &batch.narrow(0, 2, 1).unwrap()) < 1e-5);
}

#[test]
fn half_precision_weights_stay_close_to_f32() {
    let expected = &load_fixture("clip", "embeddings.safetensors")["pooled_quick_gelu"];
    // Outputs are LayerNorm'd (order 1); bf16 keeps 8 mantissa bits, f16 11.
    for (dtype, tol) in [(DType::BF16, 0.06), (DType::F16, 0.01)] {
        let enc = encoder(
            load_fixture("clip", "weights.safetensors"),
            &VisionConfig::tiny(),
            dtype,
        )
        .unwrap();
        assert_eq!(enc.dtype(), dtype);
        let got = enc.forward(&pixels()).unwrap();
        assert_eq!(got.dtype(), dtype);
        let err = max_abs_diff(&got, expected);
        assert!(err < tol, "{dtype:?}: max abs error {err}");
    }
}

#[test]
fn expected_tensors_is_the_file_layout() {
    let file = load_fixture("clip", "weights.safetensors");
    let listed = expected_tensors(&VisionConfig::tiny());
    assert_eq!(listed.len(), file.len());
    for (name, shape) in &listed {
        let t = file
            .get(name)
            .unwrap_or_else(|| panic!("{name} listed but not in the file"));
        assert_eq!(t.dims(), shape.as_slice(), "{name}");
    }
}

#[test]
fn a_missing_tensor_is_named() {
    for name in [
        "vision_model.embeddings.class_embedding",
        "vision_model.encoder.layers.1.self_attn.v_proj.bias",
        "vision_model.post_layernorm.weight",
    ] {
        let mut weights = load_fixture("clip", "weights.safetensors");
        weights.remove(name);
        let err = encoder(weights, &VisionConfig::tiny(), DType::F32)
            .unwrap_err()
            .to_string();
        assert!(err.contains(name), "error `{err}` does not name {name}");
    }
}

#[test]
fn a_misshaped_tensor_is_named() {
    for (name, shape) in [
        (
            "vision_model.embeddings.position_embedding.weight",
            vec![196, 64],
        ),
        (
            "vision_model.encoder.layers.0.mlp.fc1.weight",
            vec![64, 128],
        ),
        (
            "vision_model.encoder.layers.1.self_attn.q_proj.weight",
            vec![64, 65],
        ),
    ] {
        let mut weights = load_fixture("clip", "weights.safetensors");
        weights.insert(
            name.to_string(),
            Tensor::zeros(shape, DType::F32, &Device::Cpu).unwrap(),
        );
        let err = encoder(weights, &VisionConfig::tiny(), DType::F32)
            .unwrap_err()
            .to_string();
        assert!(err.contains(name), "error `{err}` does not name {name}");
    }
}

#[test]
fn pixels_of_the_wrong_size_are_refused() {
    let enc = encoder(
        load_fixture("clip", "weights.safetensors"),
        &VisionConfig::tiny(),
        DType::F32,
    )
    .unwrap();
    let wrong = Tensor::zeros((1, 3, 160, 224), DType::F32, &Device::Cpu).unwrap();
    let err = enc.forward(&wrong).unwrap_err().to_string();
    assert!(err.contains("[1, 3, 160, 224]"), "{err}");
}
