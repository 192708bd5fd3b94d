//! Training through the vision encoder: gradients of every parameter against PyTorch
//! (tools/reference/clip_reference.py, gradients.safetensors).

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarBuilder;
use policy_model::vision::{VisionConfig, VisionEncoder};

mod common;
use common::*;

#[test]
fn every_parameter_gradient_matches_pytorch() {
    let vars: HashMap<String, Var> = load_fixture("clip", "weights.safetensors")
        .into_iter()
        .map(|(k, t)| (k, Var::from_tensor(&t).unwrap()))
        .collect();
    let tensors = vars
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let enc = VisionEncoder::new(
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
        &VisionConfig::tiny(),
    )
    .unwrap();
    let pre = load_fixture("clip", "preprocessed.safetensors");
    let pixels = Tensor::stack(
        &[
            &pre["a_224x224@224"],
            &pre["b_224x224@224"],
            &pre["small_160x120@224"],
        ],
        0,
    )
    .unwrap();
    let expected = load_fixture("clip", "gradients.safetensors");
    let loss = (enc.forward(&pixels).unwrap() * &expected["loss_weight"])
        .unwrap()
        .sum_all()
        .unwrap();
    let grads = loss.backward().unwrap();
    for (name, var) in &vars {
        let got = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        let want = &expected[name];
        let scale = max_abs(want);
        let err = max_abs_diff(got, want);
        assert!(scale > 0.0, "{name}: the reference gradient is zero");
        assert!(
            err <= 1e-4 * scale.max(1.0),
            "{name}: max abs error {err} (largest reference value {scale})"
        );
    }
}
