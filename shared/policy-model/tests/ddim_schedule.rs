//! DDPM schedule and DDIM sampler against diffusers (tools/reference/unet_reference.py fixtures).

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use policy_model::schedule::{DdimSampler, DdpmSchedule, DiffusionConfig};
use policy_model::unet::{ConditionalUnet1d, UnetConfig};

mod common;
use common::*;

fn schedule_json() -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(fixture_dir("unet").join("schedule.json")).expect("schedule.json"),
    )
    .expect("json")
}

#[test]
fn default_config_is_the_policy_setting_and_serde_fills_defaults() {
    let c: DiffusionConfig = serde_json::from_str("{}").unwrap();
    assert_eq!(c, DiffusionConfig::default());
    assert_eq!(c.num_train_timesteps, 100);
    assert_eq!(c.num_inference_steps, 16);
    assert!(c.clip_sample && c.set_alpha_to_one);
}

#[test]
fn ddim_timesteps_are_leading() {
    let s = DdimSampler::new(&DiffusionConfig::default()).unwrap();
    let want: Vec<usize> = schedule_json()["ddim_timesteps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(s.timesteps(), want.as_slice());
    assert_eq!(
        s.timesteps(),
        (0..16).rev().map(|i| i * 6).collect::<Vec<_>>().as_slice()
    );
}

#[test]
fn ddpm_betas_and_alphas_cumprod_match_diffusers() {
    let s = DdpmSchedule::new(&DiffusionConfig::default()).unwrap();
    let j = schedule_json();
    for (key, got) in [("betas", &s.betas), ("alphas_cumprod", &s.alphas_cumprod)] {
        let want: Vec<f64> = j[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(got.len(), want.len());
        // diffusers stores the schedule in f32.
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(
                (g - w).abs() < 1e-6 * w.abs().max(1e-3),
                "{key}[{i}]: {g} vs {w}"
            );
        }
    }
    assert!(
        (s.betas[99] - 0.999).abs() < 1e-12,
        "last beta is capped at max_beta"
    );
}

#[test]
fn add_noise_matches_diffusers() {
    let s = DdpmSchedule::new(&DiffusionConfig::default()).unwrap();
    let f = load_fixture("unet", "add_noise.safetensors");
    let t: Vec<usize> = schedule_json()["add_noise_timesteps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let got = s.add_noise(&f["x0"], &f["noise"], &t).unwrap();
    assert!(max_abs_diff(&got, &f["noisy"]) < 1e-6);
    assert!(s.add_noise(&f["x0"], &f["noise"], &t[..2]).is_err());
}

#[test]
fn ddim_step_matches_diffusers_given_its_noise_predictions() {
    let s = DdimSampler::new(&DiffusionConfig::default()).unwrap();
    let io = load_fixture("unet", "tiny_io.safetensors");
    for (i, &t) in s.timesteps().iter().enumerate() {
        let x = s
            .step(&io[&format!("traj_eps{i}")], t, &io[&format!("traj_x{i}")])
            .unwrap();
        let d = max_abs_diff(&x, &io[&format!("traj_x{}", i + 1)]);
        assert!(d < 1e-5, "step {i} (t={t}): {d}");
    }
}

#[test]
fn full_trajectory_with_the_candle_unet_matches_pytorch() {
    let weights = load_fixture("unet", "tiny_weights.safetensors")
        .into_iter()
        .map(|(k, v)| (common::lerobot::unet_name(&k), v))
        .collect();
    let io = load_fixture("unet", "tiny_io.safetensors");
    let vb = VarBuilder::from_tensors(weights, DType::F32, &Device::Cpu);
    let unet = ConditionalUnet1d::new(vb, &UnetConfig::tiny(), 5, 12).unwrap();
    let cond = unet.prepare(&io["global_cond"]).unwrap();
    let s = DdimSampler::new(&DiffusionConfig::default()).unwrap();
    let mut i = 0;
    let out = s
        .sample(io["traj_x0"].clone(), |x, t| {
            let d = max_abs_diff(x, &io[&format!("traj_x{i}")]);
            assert!(d < 1e-4, "x before step {i} (t={t}): {d}");
            i += 1;
            unet.forward(x, t, &cond)
        })
        .unwrap();
    assert_eq!(i, 16);
    let d = max_abs_diff(&out, &io["traj_x16"]);
    assert!(d < 1e-4, "final sample: {d}");
    // The trajectory must actually move away from the noise.
    assert!(max_abs_diff(&out, &io["traj_x0"]) > 0.1);
}

#[test]
fn unsupported_settings_are_rejected() {
    for c in [
        DiffusionConfig {
            beta_schedule: "linear".into(),
            ..Default::default()
        },
        DiffusionConfig {
            prediction_type: "sample".into(),
            ..Default::default()
        },
        DiffusionConfig {
            timestep_spacing: "trailing".into(),
            ..Default::default()
        },
        DiffusionConfig {
            num_inference_steps: 0,
            ..Default::default()
        },
        DiffusionConfig {
            num_inference_steps: 101,
            ..Default::default()
        },
    ] {
        assert!(DdimSampler::new(&c).is_err(), "{c:?}");
    }
}
