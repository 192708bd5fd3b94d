//! PolicyConfig presets and validation; the normaliser's arithmetic.

use candle_core::{Device, Tensor};
use policy_model::normalize::{MinMax, RANGE_EPS};
use policy_model::{NormalizationStats, Normalizer, PolicyConfig};

#[test]
fn presets_validate_and_round_trip() {
    for cfg in [PolicyConfig::tiny(), PolicyConfig::mimic_one()] {
        cfg.validate().unwrap();
        let back: PolicyConfig = serde_json::from_str(&cfg.to_json()).unwrap();
        assert_eq!(back, cfg);
    }
}

#[test]
fn mimic_one_is_the_paper_recipe() {
    let c = PolicyConfig::mimic_one();
    assert_eq!(c.vision, policy_model::VisionConfig::vit_b16());
    assert_eq!(c.unet.down_dims, [256, 512, 1024]);
    assert_eq!(
        (
            c.unet.kernel_size,
            c.unet.n_groups,
            c.unet.diffusion_step_embed_dim
        ),
        (5, 8, 128)
    );
    assert_eq!((c.obs_horizon, c.action_horizon, c.action_dim), (2, 48, 25));
    assert_eq!(c.cameras, ["wrist_top", "wrist_bottom", "overhead"]);
    assert_eq!(c.state_projection, None);
    assert_eq!(c.diffusion.num_inference_steps, 16);
    // 2 steps x (3 cameras x 768 + 25 state).
    assert_eq!(c.global_cond_dim(), 2 * (3 * 768 + 25));
}

#[test]
fn defaults_fill_optional_fields() {
    let full = PolicyConfig::tiny();
    let mut v = serde_json::to_value(&full).unwrap();
    let obj = v.as_object_mut().unwrap();
    for k in [
        "cameras",
        "obs_horizon",
        "action_horizon",
        "action_dim",
        "state_dim",
        "state_projection",
        "vision_weights",
        "image",
    ] {
        obj.remove(k);
    }
    let back: PolicyConfig = serde_json::from_value(v).unwrap();
    assert_eq!(back, full);
}

fn stats(min: Vec<f32>, max: Vec<f32>) -> NormalizationStats {
    let mm = MinMax { min, max };
    NormalizationStats {
        state: mm.clone(),
        action: mm,
        zero_range_eps: None,
    }
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn min_max_maps_to_minus_one_one_and_back() {
    let n = Normalizer::new(stats(vec![-0.15, 0.0, 2.0], vec![0.15, 1.6, 2.0]), 3, 3).unwrap();
    let x = Tensor::new(
        &[[-0.15f32, 0.0, 2.0], [0.15, 1.6, 2.5], [0.0, 0.8, 1.0]],
        &Device::Cpu,
    )
    .unwrap();
    let y = values(&n.normalize_action(&x).unwrap());
    let want = [-1.0, -1.0, 0.0, 1.0, 1.0, 0.5, 0.0, 0.0, -1.0];
    for (a, b) in y.iter().zip(want) {
        assert!((a - b).abs() < 1e-6, "{y:?}");
    }
    let back = values(
        &n.denormalize_action(&n.normalize_action(&x).unwrap())
            .unwrap(),
    );
    for (a, b) in back.iter().zip(values(&x)) {
        assert!((a - b).abs() < 1e-6, "{back:?}");
    }
}

#[test]
fn zero_range_dimension_is_shifted_not_scaled() {
    // Diffusion Policy's rule: constant -> 0, deviations pass with scale 1 (no 1/eps blow-up).
    let c = 0.7f32;
    let n = Normalizer::new(stats(vec![c], vec![c + RANGE_EPS / 2.0]), 1, 1).unwrap();
    let x = Tensor::new(&[[c], [c + 0.1]], &Device::Cpu).unwrap();
    let y = values(&n.normalize_state(&x).unwrap());
    assert!(y[0].abs() < 1e-6 && (y[1] - 0.1).abs() < 1e-6, "{y:?}");
    let back = values(
        &n.denormalize_state(&n.normalize_state(&x).unwrap())
            .unwrap(),
    );
    assert!((back[0] - c).abs() < 1e-6 && (back[1] - c - 0.1).abs() < 1e-6);
}

#[test]
fn normalizer_refuses_bad_ranges() {
    let e = Normalizer::new(stats(vec![0.0; 2], vec![1.0; 2]), 3, 3).unwrap_err();
    assert!(e.contains("state.min") && e.contains("expected 3"), "{e}");
    let e = Normalizer::new(stats(vec![0.0, 2.0], vec![1.0, 1.0]), 2, 2).unwrap_err();
    assert!(e.contains("state.min[1]"), "{e}");
    let e = Normalizer::new(stats(vec![0.0, 0.0], vec![1.0, f32::INFINITY]), 2, 2).unwrap_err();
    assert!(e.contains("state.max[1]"), "{e}");
    let n = Normalizer::new(stats(vec![0.0; 2], vec![1.0; 2]), 2, 2).unwrap();
    let wrong = Tensor::zeros((4, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(
        n.normalize_state(&wrong)
            .unwrap_err()
            .to_string()
            .contains("state")
    );
}

#[test]
fn station_default_ranges() {
    let s = NormalizationStats::station_default();
    assert_eq!(s.state.min.len(), 25);
    assert_eq!((s.action.min[0], s.action.max[2]), (-0.15, 0.15));
    assert_eq!((s.action.min[3], s.action.max[8]), (-1.0, 1.0));
    assert_eq!((s.action.min[9], s.action.max[24]), (0.0, 1.6));
    Normalizer::new(s, 25, 25).unwrap();
}
