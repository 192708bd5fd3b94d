//! Vision config: ViT-B/16 geometry and parameter count, serde, validation.

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use policy_model::vision::{VisionActivation, VisionConfig, VisionEncoder, expected_tensors};

/// Parameters of a CLIP vision tower from its sizes, written out independently of
/// `expected_tensors`.
fn parameters_from_sizes(c: &VisionConfig) -> usize {
    let (h, i, p) = (c.hidden_size, c.intermediate_size, c.patch_size);
    let tokens = (c.image_size / p).pow(2) + 1;
    let embeddings = h * c.num_channels * p * p + h + tokens * h;
    let layer_norm = 2 * h;
    let layer = 4 * (h * h + h) + 2 * layer_norm + (h * i + i) + (i * h + h);
    embeddings + 2 * layer_norm + c.num_hidden_layers * layer
}

#[test]
fn vit_b16_builds_from_a_random_varmap_with_its_parameter_count() {
    let cfg = VisionConfig::vit_b16();
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    VisionEncoder::new(vb, &cfg).unwrap();
    let vars = varmap.data().lock().unwrap();
    let built: usize = vars.values().map(|v| v.elem_count()).sum();
    assert_eq!(built, parameters_from_sizes(&cfg));
    assert_eq!(cfg.num_parameters(), built);
    // openai/clip-vit-base-patch16's vision tower without its 768 -> 512 projection (86.19 M with it).
    assert_eq!(built, 85_799_424);
    let listed = expected_tensors(&cfg);
    assert_eq!(listed.len(), vars.len());
    for (name, shape) in &listed {
        let var = vars
            .get(name)
            .unwrap_or_else(|| panic!("{name} listed but not read"));
        assert_eq!(var.dims(), shape.as_slice(), "{name}");
    }
}

#[test]
fn tiny_config_counts_like_the_reference() {
    // tools/reference/clip_reference.py prints 129024 for CLIPVisionModel(tiny).
    assert_eq!(VisionConfig::tiny().num_parameters(), 129_024);
    assert_eq!(parameters_from_sizes(&VisionConfig::tiny()), 129_024);
}

#[test]
fn reads_a_hugging_face_vision_config() {
    // The vision_config of openai/clip-vit-base-patch16's config.json (keys we do not use ignored).
    let json = r#"{
        "attention_dropout": 0.0, "dropout": 0.0, "hidden_act": "quick_gelu", "hidden_size": 768,
        "image_size": 224, "initializer_factor": 1.0, "initializer_range": 0.02,
        "intermediate_size": 3072, "layer_norm_eps": 1e-05, "model_type": "clip_vision_model",
        "num_attention_heads": 12, "num_channels": 3, "num_hidden_layers": 12, "patch_size": 16,
        "projection_dim": 512
    }"#;
    let cfg: VisionConfig = serde_json::from_str(json).unwrap();
    assert_eq!(cfg, VisionConfig::vit_b16());
    let back = serde_json::to_value(VisionConfig {
        hidden_act: VisionActivation::Gelu,
        ..cfg
    })
    .unwrap();
    assert_eq!(back["hidden_act"], "gelu");
    assert!(serde_json::from_str::<VisionConfig>(&json.replace("quick_gelu", "relu")).is_err());
}

#[test]
fn sizes_that_cannot_be_built_are_refused() {
    let bad_heads = VisionConfig {
        num_attention_heads: 5,
        ..VisionConfig::tiny()
    };
    assert!(
        bad_heads
            .validate()
            .unwrap_err()
            .to_string()
            .contains("num_attention_heads")
    );
    let bad_patch = VisionConfig {
        image_size: 200,
        ..VisionConfig::tiny()
    };
    assert!(
        bad_patch
            .validate()
            .unwrap_err()
            .to_string()
            .contains("patch_size")
    );
    let zero = VisionConfig {
        num_hidden_layers: 0,
        ..VisionConfig::tiny()
    };
    assert!(zero.validate().is_err());
    let vb = VarBuilder::zeros(DType::F32, &Device::Cpu);
    assert!(VisionEncoder::new(vb, &bad_heads).is_err());
    assert!(VisionConfig::vit_b16().validate().is_ok());
}
