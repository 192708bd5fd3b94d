//! The trainer's AdamW against `torch.optim.AdamW` (tools/reference/gradient_reference.py,
//! fixtures/training/adamw_probe: three steps with given gradients, some near eps and some zero,
//! a large weight decay so that the decoupled decay and both bias corrections show), and the
//! gradient clip against torch's `clip_grad_norm_` rule.

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor, Var};
use train::adamw::{AdamW, AdamWParams, clip_grad_norm};

const TOLERANCE: f64 = 1e-6;

fn fixture() -> (serde_json::Value, HashMap<String, Tensor>) {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../reference/fixtures/training");
    let meta = std::fs::read_to_string(dir.join("adamw_probe.json")).expect("fixture json");
    let tensors =
        candle_core::safetensors::load(dir.join("adamw_probe.safetensors"), &Device::Cpu).unwrap();
    (serde_json::from_str(&meta).unwrap(), tensors)
}

fn group(t: &HashMap<String, Tensor>, prefix: &str) -> Vec<(String, Tensor)> {
    let p = format!("{prefix}.");
    let mut v: Vec<(String, Tensor)> = t
        .iter()
        .filter_map(|(k, v)| k.strip_prefix(&p).map(|n| (n.to_string(), v.clone())))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

fn rel_err(a: &Tensor, b: &Tensor) -> f64 {
    let d = (a - b).unwrap().sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
    let n = b.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
    (d as f64).sqrt() / (n as f64).sqrt().max(1e-12)
}

#[test]
fn adamw_matches_torch_over_three_steps() {
    let (meta, t) = fixture();
    let h = &meta["adamw"];
    let params = AdamWParams {
        beta1: h["betas"][0].as_f64().unwrap(),
        beta2: h["betas"][1].as_f64().unwrap(),
        eps: h["eps"].as_f64().unwrap(),
        weight_decay: h["weight_decay"].as_f64().unwrap(),
    };
    let lr = h["lr"].as_f64().unwrap();
    let names_params = group(&t, "param");
    let vars: Vec<Var> = names_params
        .iter()
        .map(|(_, p)| Var::from_tensor(p).unwrap())
        .collect();
    let mut opt = AdamW::new(params, &vars).unwrap();
    let mut worst = 0f64;
    for step in 1..=3 {
        // A surrogate loss sum(p * g) has exactly the fixture's gradient g.
        let grads = group(&t, &format!("grad{step}"));
        let mut loss = Tensor::zeros((), candle_core::DType::F32, &Device::Cpu).unwrap();
        for (v, (_, g)) in vars.iter().zip(&grads) {
            loss = (loss + (v.as_tensor() * g).unwrap().sum_all().unwrap()).unwrap();
        }
        let store = loss.backward().unwrap();
        opt.step(&vars, &store, lr).unwrap();
        for (v, (name, want)) in vars.iter().zip(group(&t, &format!("after{step}"))) {
            let e = rel_err(v.as_tensor(), &want);
            assert!(e < TOLERANCE, "step {step} {name}: relative error {e:.3e}");
            worst = worst.max(e);
        }
    }
    assert_eq!(opt.step, 3);
    eprintln!("adamw vs torch: worst relative error {worst:.3e}");
}

#[test]
fn the_clip_scales_to_the_max_norm_and_leaves_small_gradients_alone() {
    let a = Var::from_tensor(&Tensor::new(&[3f32, 0.0], &Device::Cpu).unwrap()).unwrap();
    let b = Var::from_tensor(&Tensor::new(&[4f32], &Device::Cpu).unwrap()).unwrap();
    let vars = [a.clone(), b.clone()];
    let loss = || {
        let g1 = Tensor::new(&[3f32, 0.0], &Device::Cpu).unwrap();
        let g2 = Tensor::new(&[4f32], &Device::Cpu).unwrap();
        ((a.as_tensor() * g1).unwrap().sum_all().unwrap()
            + (b.as_tensor() * g2).unwrap().sum_all().unwrap())
        .unwrap()
    };
    let mut g = loss().backward().unwrap();
    let norm = clip_grad_norm(&vars, &mut g, 1.0).unwrap();
    assert!((norm - 5.0).abs() < 1e-9);
    let ga = g.get(&a).unwrap().to_vec1::<f32>().unwrap();
    assert!((ga[0] - 3.0 / 5.0).abs() < 1e-6, "{ga:?}");
    let mut g = loss().backward().unwrap();
    clip_grad_norm(&vars, &mut g, 10.0).unwrap();
    assert_eq!(g.get(&b).unwrap().to_vec1::<f32>().unwrap(), vec![4.0]);
}
