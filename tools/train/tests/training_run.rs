//! The trainer on a small generated dataset: the loss falls, a checkpoint loads as the policy
//! server loads it, a resumed run computes exactly what the uninterrupted run computes, and bad
//! input says what is wrong.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use candle_core::{DType, Device, Tensor};
use policy_model::{DiffusionPolicy, PolicyConfig};
use train::config::TrainConfig;
use train::data::{TrainingSet, camera_keys};
use train::synthetic::{SyntheticSpec, write_dataset};
use train::trainer::{DatasetInfo, Trainer};

fn temp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("train-test-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The tiny policy at 32 x 32 pixels (4 x 4 patches): the structure of the real one, fast.
pub fn small_policy() -> PolicyConfig {
    let mut p = PolicyConfig::tiny();
    p.vision.image_size = 32;
    p.vision.patch_size = 8;
    p.image.out_size = 32;
    p.action_horizon = 16;
    p.name = "small".into();
    p
}

/// One generated dataset shared by the tests of this binary (ffmpeg encodes it once).
fn dataset() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let root = temp("dataset");
        write_dataset(
            &root,
            &SyntheticSpec {
                episodes: 5,
                frames: 30,
                side: 40,
                cameras: small_policy().cameras,
                seed: 3,
            },
        )
        .expect("the generated dataset writes");
        root
    })
}

fn small_config() -> TrainConfig {
    TrainConfig {
        batch_size: 4,
        steps: Some(60),
        warmup_steps: 5,
        // Higher than the recipe's 3e-4: a short run must show learning (lerobot's own UNet at
        // this size and rate goes from 1.0 to 0.77 in 200 steps).
        lr: 2e-3,
        val_fraction: 0.2,
        val_samples: 16,
        ..TrainConfig::mimic_one()
    }
}

fn training_set(cfg: &TrainConfig) -> TrainingSet {
    let policy = small_policy();
    let episodes = policy_samples::lerobot::load(dataset(), &camera_keys(&policy)).unwrap();
    TrainingSet::new(episodes, &policy, cfg.crop, cfg.val_fraction, cfg.seed).unwrap()
}

fn trainer(cfg: &TrainConfig, data: &TrainingSet) -> Trainer {
    let policy = small_policy();
    let weights = policy_model::checkpoint::random_weights(&policy, 11).unwrap();
    let info = DatasetInfo::of("generated", data);
    Trainer::new(cfg.clone(), policy, weights, data, info, &Device::Cpu).unwrap()
}

fn params(dir: &Path) -> Vec<(String, Vec<f32>)> {
    let t = candle_core::safetensors::load(dir.join(train::trainer::STATE_TENSORS), &Device::Cpu)
        .unwrap();
    let mut v: Vec<(String, Vec<f32>)> = t
        .into_iter()
        .map(|(k, t)| (k, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn the_split_holds_out_whole_episodes_and_the_stats_come_from_training_episodes_only() {
    let cfg = small_config();
    let data = training_set(&cfg);
    assert_eq!(data.val_episodes.len(), 1);
    assert_eq!(data.train_episodes.len(), 4);
    assert_eq!(data.train.len(), 4 * 30);
    assert_eq!(data.val.len(), 30);
    for r in &data.val {
        assert!(data.val_episodes.contains(&r.episode));
    }
    // The hand closes to 0.4 + 0.05 j rad: joint 15 reaches 1.15 in the targets.
    let a = &data.stats.action;
    assert!((a.max[9 + 15] - 1.15).abs() < 1e-3, "{:?}", a.max);
}

#[test]
fn a_batch_has_the_model_layout_normalised_and_augmented_only_in_training() {
    use train::data::{Stream, rng};
    let cfg = small_config();
    let data = training_set(&cfg);
    let refs = &data.train[..3];
    let b = |aug: bool| {
        let mut g = rng(1, Stream::Augment, 0);
        let mut n = rng(1, Stream::Noise, 0);
        let jitter = cfg.color_jitter;
        data.batch(refs, aug.then_some((&mut g, jitter.as_ref())), &mut n, 100, &Device::Cpu)
            .unwrap()
    };
    let (plain, plain2, augmented) = (b(false), b(false), b(true));
    assert_eq!(plain.pixels.dims(), &[3 * 2 * 3, 3, 32, 32]);
    assert_eq!(plain.actions.dims(), &[3, 16, 25]);
    assert_eq!(plain.state.dims(), &[3, 2, 25]);
    let max_abs = |t: &Tensor| t.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(max_abs(&plain.actions) <= 1.0 + 1e-4);
    let diff = |a: &Tensor, b: &Tensor| max_abs(&(a - b).unwrap());
    assert_eq!(diff(&plain.pixels, &plain2.pixels), 0.0, "validation batches repeat");
    assert!(diff(&plain.pixels, &augmented.pixels) > 0.05, "training batches are augmented");
    assert_eq!(diff(&plain.actions, &augmented.actions), 0.0, "augmentation leaves the actions");
}

#[test]
fn training_lowers_the_loss_and_the_checkpoint_loads_as_the_server_loads_it() {
    let cfg = small_config();
    let data = training_set(&cfg);
    let mut t = trainer(&cfg, &data);
    let before = t.validation_loss(&data).unwrap().unwrap();
    let mut losses = Vec::new();
    while !t.is_done() {
        losses.push(t.train_step(&data).unwrap().loss);
    }
    let after = t.validation_loss(&data).unwrap().unwrap();
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let (first, last) = (mean(&losses[..10]), mean(&losses[losses.len() - 10..]));
    eprintln!("train loss {first:.4} -> {last:.4}, validation {before:.4} -> {after:.4}");
    // The validation loss is measured on the same noise and timesteps each time: the firmer
    // figure (1.14 -> 0.98 here); the training loss of 10-step windows is noisier (1.05 -> 0.99).
    assert!(last < first, "train loss {first} -> {last}");
    assert!(after < 0.93 * before, "validation loss {before} -> {after}");

    let dir = temp("checkpoint");
    t.save(&dir, &data).unwrap();
    let policy = DiffusionPolicy::load(&dir, &Device::Cpu, DType::F32).unwrap();
    assert_eq!(policy.config().image.crop, 0.95);
    assert!(policy.model_id().starts_with("small@"));
    let norm = policy.normalizer().stats();
    assert_eq!(norm.action.max, data.stats.action.max.to_vec());
    policy.warm_up(1).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_resumed_run_computes_exactly_what_the_uninterrupted_run_computes() {
    let cfg = TrainConfig {
        steps: Some(6),
        ..small_config()
    };
    let data = training_set(&cfg);
    let mut whole = trainer(&cfg, &data);
    for _ in 0..6 {
        whole.train_step(&data).unwrap();
    }
    let whole_dir = temp("whole");
    whole.save(&whole_dir, &data).unwrap();

    let mut first = trainer(&cfg, &data);
    for _ in 0..3 {
        first.train_step(&data).unwrap();
    }
    let half = temp("half");
    first.save(&half, &data).unwrap();
    drop(first);
    let mut resumed = Trainer::resume(&half, &data, "generated", &Device::Cpu).unwrap();
    assert_eq!(resumed.step, 3);
    for _ in 0..3 {
        resumed.train_step(&data).unwrap();
    }
    let resumed_dir = temp("resumed");
    resumed.save(&resumed_dir, &data).unwrap();
    let (a, b) = (params(&whole_dir), params(&resumed_dir));
    assert_eq!(a.len(), b.len());
    for ((na, va), (nb, vb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert!(va == vb, "{na} differs after the resume");
    }
    for d in [whole_dir, half, resumed_dir] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn resuming_on_another_dataset_or_a_missing_folder_says_so() {
    let cfg = TrainConfig {
        steps: Some(2),
        ..small_config()
    };
    let data = training_set(&cfg);
    let mut t = trainer(&cfg, &data);
    t.train_step(&data).unwrap();
    let dir = temp("other");
    t.save(&dir, &data).unwrap();
    let other = TrainingSet::new(
        data.episodes[..4].to_vec(),
        &small_policy(),
        cfg.crop,
        cfg.val_fraction,
        cfg.seed,
    )
    .unwrap();
    let e = Trainer::resume(&dir, &other, "generated", &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("the dataset differs"), "{e}");
    let e = Trainer::resume(&dir.join("nothing"), &data, "generated", &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("training_state.json"), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_dataset_without_the_policys_cameras_is_refused_by_name() {
    let mut policy = small_policy();
    policy.cameras[2] = "side".into();
    let e = policy_samples::lerobot::load(dataset(), &camera_keys(&policy))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("observation.images.side"), "{e}");
}

#[test]
fn bad_training_options_name_the_field() {
    for (cfg, field) in [
        (TrainConfig { batch_size: 0, ..small_config() }, "batch_size"),
        (TrainConfig { crop: 1.5, ..small_config() }, "crop"),
        (TrainConfig { lr: -1.0, ..small_config() }, "lr"),
        (TrainConfig { val_fraction: 1.0, ..small_config() }, "val_fraction"),
    ] {
        let e = cfg.validate().unwrap_err();
        assert!(e.contains(field), "{e}");
    }
}

#[test]
fn a_bf16_run_computes_in_bf16_and_keeps_f32_weights_that_move() {
    let cfg = TrainConfig {
        steps: Some(2),
        bf16: true,
        ..small_config()
    };
    let data = training_set(&cfg);
    let mut t = trainer(&cfg, &data);
    let s = t.train_step(&data).unwrap();
    assert!(s.loss.is_finite() && s.grad_norm > 0.0, "{s:?}");
    t.train_step(&data).unwrap();
    let dir = temp("bf16");
    t.save(&dir, &data).unwrap();
    let moved = params(&dir);
    let start = policy_model::checkpoint::random_weights(&small_policy(), 11).unwrap();
    let name = "unet.final_conv.1.weight";
    let after = moved
        .iter()
        .find(|(n, _)| n == &format!("param.{name}"))
        .map(|(_, v)| v.clone())
        .unwrap_or_else(|| panic!("no {name}"));
    let init = start[name].flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_ne!(after, init, "the f32 weights moved");
    let _ = std::fs::remove_dir_all(dir);
}
