//! Training through the vision encoder: the loss and the gradient of every parameter against
//! transformers' CLIPVisionModel (tools/reference/clip_reference.py, gradients.safetensors), each
//! within 1e-4 in relative Frobenius norm (`||ours - ref|| / ||ref||`, per tensor).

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
    let pooled = enc.forward(&pixels).unwrap();
    let loss = (&pooled * &expected["loss_weight"])
        .unwrap()
        .sum_all()
        .unwrap();
    // transformers' loss from its pooled output, which the fixture holds.
    let embeddings = load_fixture("clip", "embeddings.safetensors");
    let want_loss = (&embeddings["pooled_quick_gelu"] * &expected["loss_weight"])
        .unwrap()
        .sum_all()
        .unwrap();
    let e = relative_error(&loss, &want_loss);
    eprintln!("clip: loss relative error {e:.3e}");
    assert!(e <= 1e-5, "loss differs by {e:e} relative");
    let grads = loss.backward().unwrap();
    let largest = vars.keys().map(|n| norm(&expected[n])).fold(0f64, f64::max);
    let mut worst = (0f64, String::new());
    for (name, var) in &vars {
        let got = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        let want = &expected[name];
        // The key projection's bias shifts all of a query's scores alike, which softmax ignores:
        // its gradient is zero but for rounding, and ours must be as small.
        if name.ends_with("self_attn.k_proj.bias") {
            let bound = 1e-6 * largest;
            assert!(norm(want) < bound && norm(got) < bound, "{name}: not zero");
            continue;
        }
        let e = relative_error(got, want);
        assert!(
            e <= 1e-4,
            "{name}: relative error {e:e} (||ref|| {})",
            norm(want)
        );
        if e > worst.0 {
            worst = (e, name.clone());
        }
    }
    eprintln!(
        "clip: worst gradient relative error {:.3e} ({})",
        worst.0, worst.1
    );
}

fn norm(t: &Tensor) -> f64 {
    t.sqr()
        .unwrap()
        .sum_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_scalar::<f64>()
        .unwrap()
        .sqrt()
}
