//! lerobot checkpoint interop against lerobot itself (tools/reference/
//! lerobot_checkpoint_reference.py, fixtures/lerobot_checkpoint): a lerobot 0.4.4
//! `DiffusionPolicy` saved by lerobot, imported, must give the action chunk lerobot computed on the
//! same inputs and noise; exported again it must be the same lerobot checkpoint.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use policy_model::lerobot::{
    CondLayout, ExportOptions, ImportOptions, export_lerobot, import_lerobot,
};
use policy_model::{DiffusionPolicy, PolicyConfig, write_random};
use serde_json::Value;

mod common;
use common::*;

/// Largest difference allowed between our chunk and lerobot's (unnormalised actions of size ~1;
/// f32 on both sides, 10 DDIM steps).
const CHUNK_TOLERANCE: f32 = 1e-4;

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("policy-lerobot-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Self(dir)
    }
    fn join(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn fixture() -> PathBuf {
    fixture_dir("lerobot_checkpoint").join("checkpoint")
}

fn io() -> HashMap<String, Tensor> {
    load_fixture("lerobot_checkpoint", "io.safetensors")
}

fn named(name: &str) -> ImportOptions {
    ImportOptions {
        name: Some(name.into()),
        ..Default::default()
    }
}

/// A copy of the fixture's lerobot folder to break.
fn copy_fixture(tmp: &TempDir) -> PathBuf {
    let dir = tmp.join("lerobot");
    std::fs::create_dir_all(&dir).unwrap();
    for entry in std::fs::read_dir(fixture()).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, dir.join(p.file_name().unwrap())).unwrap();
    }
    dir
}

fn edit_json(path: &Path, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn chunk(dir: &Path) -> Tensor {
    let policy = DiffusionPolicy::load(dir, &Device::Cpu, DType::F32).expect("imported loads");
    let io = io();
    policy
        .infer(&io["pixels"], &io["state"], &io["noise"])
        .unwrap()
}

fn import_err(dir: &Path, opts: &ImportOptions, tmp: &TempDir) -> String {
    let err = import_lerobot(dir, &tmp.join("out"), opts)
        .map(|_| ())
        .expect_err("import must fail")
        .to_string();
    eprintln!("{err}");
    err
}

#[test]
fn imported_checkpoint_gives_lerobots_chunk() {
    let tmp = TempDir::new("parity");
    let out = tmp.join("ours");
    let cfg = import_lerobot(&fixture(), &out, &named("fixture")).unwrap();
    // input_features order, not sorted: lerobot stacks the cameras in this order.
    assert_eq!(cfg.cameras, ["wrist_top", "overhead"]);
    assert_eq!((cfg.obs_horizon, cfg.action_horizon), (2, 16));
    assert_eq!(
        cfg.first_action_row, 1,
        "lerobot plays rows n_obs_steps - 1 .."
    );
    assert_eq!(cfg.diffusion.num_inference_steps, 10);
    let norm: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("normalization.json")).unwrap())
            .unwrap();
    assert!((norm["zero_range_eps"].as_f64().unwrap() - 1e-8).abs() < 1e-12);

    let io = io();
    let ours = chunk(&out);
    let want = &io["chunk"];
    let e = max_abs_diff(&ours, want);
    eprintln!(
        "lerobot chunk: max abs difference {e:.3e} (largest value {:.3})",
        max_abs(want)
    );
    assert!(
        max_abs(want) > 0.5,
        "the reference chunk is trivially small"
    );
    assert!(e < CHUNK_TOLERANCE, "chunk differs from lerobot's by {e}");
    // What lerobot's generate_actions plays is our chunk from first_action_row on.
    let played = &io["played"];
    let n = played.dim(0).unwrap();
    let ours_played = ours.narrow(0, cfg.first_action_row, n).unwrap();
    assert!(max_abs_diff(&ours_played, played) < CHUNK_TOLERANCE);
    // The constant action dimension comes out at its value, as lerobot's unnormaliser gives it.
    let col7 = ours.narrow(1, 7, 1).unwrap();
    assert!(max_abs_diff(&col7, &want.narrow(1, 7, 1).unwrap()) < 1e-6);
}

#[test]
fn the_film_reorder_matters() {
    let tmp = TempDir::new("film");
    let out = tmp.join("ours");
    let cfg = import_lerobot(&fixture(), &out, &named("fixture")).unwrap();
    // The same import with lerobot's column order left in the FiLM projections.
    let unordered = tmp.join("unordered");
    std::fs::create_dir_all(&unordered).unwrap();
    for f in ["config.json", "normalization.json"] {
        std::fs::copy(out.join(f), unordered.join(f)).unwrap();
    }
    let layout = CondLayout::for_config(&cfg);
    let step = cfg.unet.diffusion_step_embed_dim;
    let mut ts =
        candle_core::safetensors::load(out.join("model.safetensors"), &Device::Cpu).unwrap();
    let mut permuted = 0;
    for (name, t) in ts.iter_mut() {
        if name.ends_with(".cond_encoder.1.weight") {
            let back = layout.lerobot_film_weight(t, step).unwrap();
            assert!(max_abs_diff(&back, t) > 0.0, "{name} unchanged");
            *t = back;
            permuted += 1;
        }
    }
    assert_eq!(
        permuted, 8,
        "two blocks per down level (2), two mid, two per up level (1)"
    );
    candle_core::safetensors::save(&ts, unordered.join("model.safetensors")).unwrap();
    let right = chunk(&out);
    let wrong = chunk(&unordered);
    let d = max_abs_diff(&right, &wrong);
    eprintln!("without the FiLM reorder the chunk moves by {d:.3}");
    assert!(d > 0.05, "the reorder changed nothing ({d})");
}

#[test]
fn export_then_import_round_trips() {
    let tmp = TempDir::new("round");
    let a = tmp.join("a");
    let lerobot = tmp.join("lerobot");
    let b = tmp.join("b");
    import_lerobot(&fixture(), &a, &named("fixture")).unwrap();
    export_lerobot(&a, &lerobot, &ExportOptions::default()).unwrap();
    import_lerobot(&lerobot, &b, &named("fixture")).unwrap();
    for f in ["config.json", "normalization.json"] {
        let read = |d: &Path| std::fs::read_to_string(d.join(f)).unwrap();
        assert_eq!(read(&a), read(&b), "{f}");
    }
    let load = |p: PathBuf| candle_core::safetensors::load(p, &Device::Cpu).unwrap();
    let same = |x: &HashMap<String, Tensor>, y: &HashMap<String, Tensor>, what: &str| {
        let mut kx: Vec<_> = x.keys().collect();
        let mut ky: Vec<_> = y.keys().collect();
        kx.sort();
        ky.sort();
        assert_eq!(kx, ky, "{what}: tensor names");
        for (k, t) in x {
            assert_eq!(max_abs_diff(t, &y[k]), 0.0, "{what}: {k}");
        }
    };
    same(
        &load(a.join("model.safetensors")),
        &load(b.join("model.safetensors")),
        "ours",
    );
    // The exported weights and statistics are lerobot's original ones, names and column order.
    same(
        &load(fixture().join("model.safetensors")),
        &load(lerobot.join("model.safetensors")),
        "lerobot weights",
    );
    for f in [
        "policy_preprocessor_step_3_normalizer_processor.safetensors",
        "policy_postprocessor_step_0_unnormalizer_processor.safetensors",
    ] {
        same(&load(fixture().join(f)), &load(lerobot.join(f)), f);
    }
    let cfg = |d: &Path| -> Value {
        serde_json::from_str(&std::fs::read_to_string(d.join("config.json")).unwrap()).unwrap()
    };
    let (want, got) = (cfg(&fixture()), cfg(&lerobot));
    for key in want.as_object().unwrap().keys() {
        if key == "push_to_hub" {
            continue;
        }
        assert_eq!(want[key], got[key], "lerobot config.json `{key}`");
    }
}

#[test]
fn a_vision_file_supplies_a_missing_tower() {
    let tmp = TempDir::new("vision");
    let dir = copy_fixture(&tmp);
    let weights = dir.join("model.safetensors");
    let all = candle_core::safetensors::load(&weights, &Device::Cpu).unwrap();
    let (clip, rest): (HashMap<_, _>, HashMap<_, _>) = all
        .into_iter()
        .partition(|(k, _)| k.starts_with("diffusion.rgb_encoder.clip."));
    candle_core::safetensors::save(&rest, &weights).unwrap();
    let err = import_err(&dir, &ImportOptions::default(), &tmp);
    assert!(
        err.contains("model.safetensors") && err.contains("--vision"),
        "{err}"
    );
    // A Hugging Face CLIP file: the tower under vision_model.*, and a text tower to ignore.
    let mut hf: HashMap<String, Tensor> = clip
        .into_iter()
        .map(|(k, v)| (k["diffusion.rgb_encoder.clip.".len()..].to_string(), v))
        .collect();
    hf.insert(
        "text_model.embeddings.token_embedding.weight".into(),
        Tensor::zeros((4, 2), DType::F32, &Device::Cpu).unwrap(),
    );
    let file = tmp.join("clip.safetensors");
    candle_core::safetensors::save(&hf, &file).unwrap();
    let out = tmp.join("ours");
    let opts = ImportOptions {
        vision: Some(file),
        ..Default::default()
    };
    import_lerobot(&dir, &out, &opts).unwrap();
    let e = max_abs_diff(&chunk(&out), &io()["chunk"]);
    assert!(e < CHUNK_TOLERANCE, "{e}");
}

#[test]
fn missing_files_are_named() {
    let tmp = TempDir::new("missing");
    let err = import_err(&tmp.join("nowhere"), &ImportOptions::default(), &tmp);
    assert!(err.contains("nowhere"), "{err}");
    for file in [
        "config.json",
        "model.safetensors",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
        "policy_preprocessor_step_3_normalizer_processor.safetensors",
        "clip_vision_config.json",
    ] {
        let dir = copy_fixture(&tmp);
        std::fs::remove_file(dir.join(file)).unwrap();
        let err = import_err(&dir, &ImportOptions::default(), &tmp);
        assert!(err.contains(file), "{file}: {err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn a_resnet_encoder_is_refused() {
    let tmp = TempDir::new("resnet");
    let dir = copy_fixture(&tmp);
    let weights = dir.join("model.safetensors");
    let mut ts: HashMap<String, Tensor> = candle_core::safetensors::load(&weights, &Device::Cpu)
        .unwrap()
        .into_iter()
        .filter(|(k, _)| !k.starts_with("diffusion.rgb_encoder."))
        .collect();
    ts.insert(
        "diffusion.rgb_encoder.backbone.0.weight".into(),
        Tensor::zeros((64, 3, 7, 7), DType::F32, &Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&ts, &weights).unwrap();
    let err = import_err(&dir, &ImportOptions::default(), &tmp);
    assert!(
        err.contains("model.safetensors")
            && err.contains("`vision_backbone`")
            && err.contains("resnet18")
            && err.contains("diffusion.rgb_encoder.backbone.0.weight"),
        "{err}"
    );
}

/// One edit of the lerobot config (or a processor file) and the field the error must name.
#[test]
fn what_our_model_cannot_run_is_refused_by_field() {
    type Edit = fn(&mut Value);
    // (file edited, edit, field named); the message names the file edited, except where noted.
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "config.json",
            |v| v["input_features"]["observation.state"]["shape"] = serde_json::json!([24]),
            "input_features.observation.state.shape",
        ),
        (
            "config.json",
            |v| v["output_features"]["action"]["shape"] = serde_json::json!([7]),
            "output_features.action.shape",
        ),
        (
            "config.json",
            |v| v["noise_scheduler_type"] = "DDPM".into(),
            "noise_scheduler_type",
        ),
        (
            "config.json",
            |v| v["use_film_scale_modulation"] = false.into(),
            "use_film_scale_modulation",
        ),
        (
            "config.json",
            |v| v["prediction_type"] = "sample".into(),
            "prediction_type",
        ),
        (
            "config.json",
            |v| v["beta_schedule"] = "linear".into(),
            "beta_schedule",
        ),
        (
            "config.json",
            |v| v["normalization_mapping"]["STATE"] = "MEAN_STD".into(),
            "normalization_mapping.STATE",
        ),
        (
            "config.json",
            |v| v["use_separate_rgb_encoder_per_camera"] = true.into(),
            "use_separate_rgb_encoder_per_camera",
        ),
        (
            "config.json",
            |v| {
                v["input_features"]["observation.environment_state"] =
                    serde_json::json!({"type": "ENV", "shape": [3]})
            },
            "input_features.observation.environment_state",
        ),
        (
            "policy_preprocessor.json",
            |v| v["steps"][3]["config"]["norm_map"]["ACTION"] = "MEAN_STD".into(),
            "steps[3].config.norm_map.ACTION",
        ),
        (
            "clip_vision_config.json",
            |v| v["hidden_size"] = 16.into(),
            // The FiLM projections of model.safetensors no longer fit the conditioning's width.
            "diffusion.unet.down_modules.0.0.cond_encoder.1.weight",
        ),
    ];
    let tmp = TempDir::new("refused");
    for (file, edit, field) in cases {
        let dir = copy_fixture(&tmp);
        edit_json(&dir.join(file), edit);
        let err = import_err(&dir, &ImportOptions::default(), &tmp);
        let named = if file == "clip_vision_config.json" {
            "model.safetensors"
        } else {
            file
        };
        assert!(
            err.contains(named) && err.contains(field),
            "{file} {field}: {err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn export_refuses_what_lerobot_would_run_differently() {
    let tmp = TempDir::new("export");
    // Our own policies play their chunk from row 0; lerobot from n_obs_steps - 1.
    let ours = tmp.join("tiny");
    write_random(&ours, &PolicyConfig::tiny(), 1).unwrap();
    let err = export_lerobot(&ours, &tmp.join("l1"), &ExportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("config.json") && err.contains("first_action_row"),
        "{err}"
    );
    let cfg = PolicyConfig {
        first_action_row: 1,
        state_projection: Some(8),
        ..PolicyConfig::tiny()
    };
    let proj = tmp.join("proj");
    write_random(&proj, &cfg, 1).unwrap();
    let err = export_lerobot(&proj, &tmp.join("l2"), &ExportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("state_projection"), "{err}");
}
