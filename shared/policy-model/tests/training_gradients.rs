//! Training against the peer code (tools/reference/gradient_reference.py, fixtures/training):
//! lerobot's UNet and `compute_loss`, diffusers' `add_noise`, transformers' CLIP tower,
//! `torch.optim.AdamW`. Every parameter's gradient must be within 1e-4 of the reference in
//! relative Frobenius norm (`||ours - ref|| / ||ref||`, per tensor), the loss within 1e-5 relative,
//! the parameters after AdamW within 1e-6.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use policy_model::schedule::{DdpmSchedule, DiffusionConfig};
use policy_model::training::{DiffusionBatch, epsilon_loss, policy_loss};
use policy_model::unet::{ConditionalUnet1d, UnetConfig};
use policy_model::vision::VisionConfig;
use policy_model::{PolicyConfig, PolicyNetworks};

mod common;
use common::lerobot::{CondLayout, unet_name};
use common::*;

const GRAD_TOLERANCE: f64 = 1e-4;
const LOSS_TOLERANCE: f64 = 1e-5;
const ADAMW_TOLERANCE: f64 = 1e-6;

struct Fixture {
    meta: serde_json::Value,
    tensors: HashMap<String, Tensor>,
}

impl Fixture {
    fn load(case: &str) -> Self {
        let path = fixture_dir("training").join(format!("{case}.json"));
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        Self {
            meta: serde_json::from_str(&text).expect("fixture json"),
            tensors: load_fixture("training", &format!("{case}.safetensors")),
        }
    }

    fn get(&self, name: &str) -> &Tensor {
        self.tensors
            .get(name)
            .unwrap_or_else(|| panic!("fixture has no `{name}`"))
    }

    /// The tensors under `prefix.` (param, grad, adamw), by the rest of their name.
    fn group(&self, prefix: &str) -> HashMap<String, Tensor> {
        let p = format!("{prefix}.");
        self.tensors
            .iter()
            .filter_map(|(k, v)| k.strip_prefix(&p).map(|n| (n.to_string(), v.clone())))
            .collect()
    }

    fn usize(&self, key: &str) -> usize {
        self.meta[key]
            .as_u64()
            .unwrap_or_else(|| panic!("meta {key}")) as usize
    }

    fn timesteps(&self) -> Vec<usize> {
        let t = self.get("timesteps").to_vec1::<i64>().unwrap();
        t.into_iter().map(|v| v as usize).collect()
    }

    fn loss(&self) -> f64 {
        self.get("loss").to_vec1::<f32>().unwrap()[0] as f64
    }
}

fn var_map(tensors: &HashMap<String, Tensor>) -> VarMap {
    let vm = VarMap::new();
    {
        let mut data = vm.data().lock().unwrap();
        for (k, t) in tensors {
            data.insert(k.clone(), Var::from_tensor(t).unwrap());
        }
    }
    vm
}

fn scalar(t: &Tensor) -> f64 {
    t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
}

/// A reference tensor whose norm is below this fraction of the largest one's is an exact zero
/// blurred by rounding, where a relative error compares noise with noise.
const ZERO_IN_EXACT_ARITHMETIC: f64 = 1e-6;

/// Relative error of every tensor against the reference (same names); all must be within
/// `tolerance`. Returns the worst, after printing the three worst.
///
/// The one tensor that is exactly zero is the attention key projection's bias: it shifts every
/// key's score for a query by the same amount, which softmax ignores. Its reference gradient is
/// rounding noise (1e-10 against gradients of 1e-3 to 1); ours must be as small.
fn check_all(
    what: &str,
    got: &HashMap<String, Tensor>,
    want: &HashMap<String, Tensor>,
    tolerance: f64,
) -> f64 {
    let mut names: Vec<&String> = want.keys().collect();
    names.sort();
    let mut got_names: Vec<&String> = got.keys().collect();
    got_names.sort();
    assert_eq!(got_names, names, "{what}: tensor sets differ");
    let norm = |t: &Tensor| -> f64 {
        scalar(
            &t.to_dtype(DType::F64)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap(),
        )
        .sqrt()
    };
    let largest = names.iter().map(|n| norm(&want[*n])).fold(0f64, f64::max);
    let zero_bound = ZERO_IN_EXACT_ARITHMETIC * largest;
    let mut errs: Vec<(f64, &String)> = Vec::new();
    for n in &names {
        if norm(&want[*n]) < zero_bound {
            assert!(
                n.ends_with("self_attn.k_proj.bias"),
                "{what}: {n} has a zero reference, only the key bias should"
            );
            let ours = norm(&got[*n]);
            assert!(
                ours < zero_bound,
                "{what}: {n} norm {ours:e}, zero in exact arithmetic"
            );
            continue;
        }
        errs.push((relative_error(&got[*n], &want[*n]), *n));
    }
    errs.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (e, n) in errs.iter().take(3) {
        eprintln!("{what}: {n} relative error {e:.3e}");
    }
    for (e, n) in &errs {
        assert!(
            *e <= tolerance,
            "{what}: {n} relative error {e:e} > {tolerance:e}"
        );
    }
    errs[0].0
}

fn gradients(vm: &VarMap, loss: &Tensor) -> HashMap<String, Tensor> {
    let grads = loss.backward().unwrap();
    vm.data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| {
            let g = grads
                .get(v.as_tensor())
                .unwrap_or_else(|| panic!("no gradient reaches {k}"));
            (k.clone(), g.clone())
        })
        .collect()
}

fn check_loss(what: &str, loss: &Tensor, want: f64) {
    let got = scalar(loss);
    let e = (got - want).abs() / want.abs();
    eprintln!("{what}: loss {got} against {want}, relative error {e:.3e}");
    assert!(e <= LOSS_TOLERANCE, "{what}: loss {got}, reference {want}");
}

#[test]
fn unet_loss_and_every_gradient_match_lerobot() {
    let fx = Fixture::load("unet");
    let cfg: UnetConfig = serde_json::from_value(fx.meta["unet"].clone()).unwrap();
    let rename = |m: HashMap<String, Tensor>| -> HashMap<String, Tensor> {
        m.into_iter().map(|(k, v)| (unet_name(&k), v)).collect()
    };
    let vm = var_map(&rename(fx.group("param")));
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let unet = ConditionalUnet1d::new(
        vb,
        &cfg,
        fx.usize("action_dim"),
        fx.usize("global_cond_dim"),
    )
    .unwrap();
    let schedule = DdpmSchedule::new(&DiffusionConfig::default()).unwrap();
    let timesteps = fx.timesteps();
    let noisy = schedule
        .add_noise(fx.get("actions"), fx.get("noise"), &timesteps)
        .unwrap();
    let e = relative_error(&noisy, fx.get("noisy"));
    assert!(e < 1e-6, "add_noise differs from diffusers' by {e:e}");

    let loss = epsilon_loss(
        &unet,
        &schedule,
        fx.get("actions"),
        fx.get("noise"),
        &timesteps,
        fx.get("global_cond"),
    )
    .unwrap();
    check_loss("unet", &loss, fx.loss());
    let got = gradients(&vm, &loss);
    check_all(
        "unet gradient",
        &got,
        &rename(fx.group("grad")),
        GRAD_TOLERANCE,
    );
}

/// The policy case's config, its parameters' names (ours) from lerobot's, and the layout of its
/// global conditioning.
struct PolicyCase {
    fx: Fixture,
    config: PolicyConfig,
    layout: CondLayout,
}

impl PolicyCase {
    fn load() -> Self {
        let fx = Fixture::load("policy");
        let vision: VisionConfig = serde_json::from_value(fx.meta["vision"].clone()).unwrap();
        let unet: UnetConfig = serde_json::from_value(fx.meta["unet"].clone()).unwrap();
        let cameras: Vec<String> = serde_json::from_value(fx.meta["cameras"].clone()).unwrap();
        let base = PolicyConfig::tiny();
        let config = PolicyConfig {
            name: "training-fixture".into(),
            image: policy_model::ImagePreprocess::clip(vision.image_size),
            vision,
            unet,
            cameras,
            obs_horizon: fx.usize("obs_horizon"),
            action_horizon: fx.usize("action_horizon"),
            action_dim: fx.usize("action_dim"),
            state_dim: fx.usize("state_dim"),
            ..base
        };
        config
            .validate()
            .expect("the fixture's config is a valid policy config");
        let layout = CondLayout {
            obs_horizon: config.obs_horizon,
            image_width: config.cameras.len() * config.vision.hidden_size,
            state_width: config.state_feature_dim(),
        };
        Self { fx, config, layout }
    }

    /// A fixture group (param, grad, adamw) under our names, FiLM columns in our order.
    fn ours(&self, group: &str) -> HashMap<String, Tensor> {
        let step_dim = self.config.unet.diffusion_step_embed_dim;
        self.fx
            .group(group)
            .into_iter()
            .map(|(k, v)| {
                if k.starts_with("vision_model.") {
                    return (k, v);
                }
                let inner = k
                    .strip_prefix("diffusion.unet.")
                    .unwrap_or_else(|| panic!("{k}: neither vision_model.* nor diffusion.unet.*"));
                let name = format!("unet.{}", unet_name(inner));
                let v = if name.ends_with(".cond_encoder.1.weight") {
                    self.layout.film_weight(&v, step_dim).unwrap()
                } else {
                    v
                };
                (name, v)
            })
            .collect()
    }

    fn networks(&self, vm: &VarMap) -> PolicyNetworks {
        let vb = VarBuilder::from_varmap(vm, DType::F32, &Device::Cpu);
        PolicyNetworks::new(&self.config, vb.clone(), vb).unwrap()
    }

    fn batch(&self) -> DiffusionBatch {
        DiffusionBatch {
            pixels: self.fx.get("pixels").clone(),
            state: self.fx.get("state").clone(),
            actions: self.fx.get("actions").clone(),
            noise: self.fx.get("noise").clone(),
            timesteps: self.fx.timesteps(),
        }
    }
}

#[test]
fn policy_loss_and_every_gradient_match_lerobot() {
    let case = PolicyCase::load();
    let vm = var_map(&case.ours("param"));
    let nets = case.networks(&vm);
    let batch = case.batch();

    // The conditioning first: the same numbers as lerobot's, in our column order.
    let c = &case.config;
    let b = batch.timesteps.len();
    let emb = nets
        .vision()
        .forward(&batch.pixels)
        .unwrap()
        .reshape((b, c.obs_horizon, c.cameras.len(), c.vision.hidden_size))
        .unwrap();
    let gc = nets.global_cond(&emb, &batch.state).unwrap();
    let want = case.layout.global_cond(case.fx.get("global_cond")).unwrap();
    let e = relative_error(&gc, &want);
    eprintln!("policy: global conditioning relative error {e:.3e}");
    assert!(e < 1e-5, "global conditioning differs by {e:e}");

    let schedule = DdpmSchedule::new(&c.diffusion).unwrap();
    let loss = policy_loss(&nets, &schedule, &batch).unwrap();
    check_loss("policy", &loss, case.fx.loss());
    let got = gradients(&vm, &loss);
    check_all("policy gradient", &got, &case.ours("grad"), GRAD_TOLERANCE);
}

/// One AdamW step of the recipe (lr 3e-4, weight decay 1e-6, betas (0.9, 0.999)) from the
/// reference parameters with the reference gradients: candle-nn's AdamW is torch's.
#[test]
fn adamw_step_matches_torch() {
    let case = PolicyCase::load();
    let hyper = &case.fx.meta["adamw"];
    let f = |k: &str| hyper[k].as_f64().unwrap();
    let params = ParamsAdamW {
        lr: f("lr"),
        beta1: hyper["betas"][0].as_f64().unwrap(),
        beta2: hyper["betas"][1].as_f64().unwrap(),
        eps: f("eps"),
        weight_decay: f("weight_decay"),
    };
    assert_eq!((params.lr, params.weight_decay), (3e-4, 1e-6));
    let vm = var_map(&case.ours("param"));
    let grads = case.ours("grad");
    let loss = surrogate_loss(&vm, &grads);
    let mut opt = AdamW::new(vm.all_vars(), params).unwrap();
    opt.step(&loss.backward().unwrap()).unwrap();
    check_all("adamw", &values(&vm), &case.ours("adamw"), ADAMW_TOLERANCE);
}

/// `sum(p * g)` over every variable: its gradient is exactly `g`, so an optimizer step can be
/// fed the reference gradients through candle's own `GradStore`.
fn surrogate_loss(vm: &VarMap, grads: &HashMap<String, Tensor>) -> Tensor {
    let data = vm.data().lock().unwrap();
    let mut total = Tensor::zeros((), DType::F32, &Device::Cpu).unwrap();
    for (k, v) in data.iter() {
        let term = (v.as_tensor() * &grads[k]).unwrap().sum_all().unwrap();
        total = (total + term).unwrap();
    }
    total
}

fn values(vm: &VarMap) -> HashMap<String, Tensor> {
    vm.data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().copy().unwrap()))
        .collect()
}

/// Three steps with a large weight decay and gradients down to eps's scale and zero, so that the
/// decoupled decay, both bias corrections and eps each change the result (fixtures/training
/// adamw_probe).
#[test]
fn adamw_matches_torch_over_three_steps_with_large_weight_decay() {
    let fx = Fixture::load("adamw_probe");
    let hyper = &fx.meta["adamw"];
    let params = ParamsAdamW {
        lr: hyper["lr"].as_f64().unwrap(),
        beta1: hyper["betas"][0].as_f64().unwrap(),
        beta2: hyper["betas"][1].as_f64().unwrap(),
        eps: hyper["eps"].as_f64().unwrap(),
        weight_decay: hyper["weight_decay"].as_f64().unwrap(),
    };
    let vm = var_map(&fx.group("param"));
    let mut opt = AdamW::new(vm.all_vars(), params.clone()).unwrap();
    let mut worst = 0f64;
    for step in 1..=3 {
        let loss = surrogate_loss(&vm, &fx.group(&format!("grad{step}")));
        opt.step(&loss.backward().unwrap()).unwrap();
        let e = check_all(
            &format!("adamw probe step {step}"),
            &values(&vm),
            &fx.group(&format!("after{step}")),
            ADAMW_TOLERANCE,
        );
        worst = worst.max(e);
    }
    // An L2-coupled decay would differ from the decoupled one by about lr * wd of the parameter
    // at the first step; the probe must be able to tell.
    assert!(params.lr * params.weight_decay > 100.0 * ADAMW_TOLERANCE);
    eprintln!("adamw probe: worst relative error {worst:.3e}");
}
