//! The `train` binary: the recorder's episodes in, checkpoints out, a run stopped and resumed,
//! and the errors a user meets first.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use episode_store::{Label, Store};
use train::synthetic::{SyntheticSpec, write_dataset};

fn temp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("train-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn train(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_train"));
    c.args(args);
    for (flag, p) in paths {
        c.arg(flag).arg(p);
    }
    c.output().expect("train runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The tiny policy at 32 x 32 pixels, as a config file.
fn small_policy(dir: &Path) -> PathBuf {
    let mut p = policy_model::PolicyConfig::tiny();
    p.vision.image_size = 32;
    p.vision.patch_size = 8;
    p.image.out_size = 32;
    p.action_horizon = 16;
    p.name = "small".into();
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("small.json");
    std::fs::write(&path, p.to_json()).unwrap();
    path
}

#[test]
fn recorded_episodes_train_stop_and_resume_into_checkpoints() {
    let dir = temp("episodes");
    let lerobot = dir.join("generated");
    write_dataset(
        &lerobot,
        &SyntheticSpec {
            episodes: 3,
            frames: 20,
            side: 40,
            cameras: vec!["wrist_top".into(), "wrist_bottom".into(), "overhead".into()],
            seed: 9,
        },
    )
    .unwrap();
    // Into the episode folder as recorded episodes (the recorder's own file writer).
    let store = Store::open(&dir.join("episodes")).unwrap();
    dataset::import::import(&lerobot, &store, "test-station", Label::Success, |_, _| {}).unwrap();
    let run = dir.join("run");
    let policy = small_policy(&dir);
    let common = ["--steps", "4", "--batch-size", "4", "--warmup-steps", "1", "--save-every", "2"];
    let mut args: Vec<&str> = common.to_vec();
    args.extend(["--stop-after", "2"]);
    let out = train(
        &args,
        &[("--episodes", store.dir()), ("--out", &run), ("--policy", &policy)],
    );
    assert!(out.status.success(), "{}", text(&out));
    let said = text(&out);
    assert!(said.contains("exporting 3 episodes"), "{said}");
    assert!(said.contains("2 steps in"), "{said}");
    assert!(run.join("dataset/meta/info.json").is_file());
    assert!(run.join("checkpoints/000002/model.safetensors").is_file());
    assert!(!run.join("checkpoints/000004").exists());

    let out = train(
        &common,
        &[
            ("--episodes", store.dir()),
            ("--out", &run),
            ("--resume", &run.join("checkpoints/000002")),
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let said = text(&out);
    assert!(said.contains("using the export"), "{said}");
    assert!(said.contains("steps 2..4"), "{said}");
    let ckpt = run.join("checkpoints/000004");
    policy_model::Checkpoint::open(&ckpt).unwrap();
    let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
    let steps: Vec<u64> = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["step"].as_u64().unwrap())
        .collect();
    assert_eq!(steps, vec![2, 4], "{log}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn missing_data_and_a_missing_cuda_build_are_clear_errors() {
    let dir = temp("errors");
    let out = train(&[], &[("--dataset", &dir.join("nothing")), ("--out", &dir.join("run"))]);
    assert!(!out.status.success());
    assert!(text(&out).contains("not a LeRobot dataset"), "{}", text(&out));
    let out = train(&[], &[("--episodes", &dir.join("nothing")), ("--out", &dir.join("run"))]);
    assert!(text(&out).contains("no such folder"), "{}", text(&out));
    std::fs::create_dir_all(dir.join("empty")).unwrap();
    let out = train(&[], &[("--episodes", &dir.join("empty")), ("--out", &dir.join("run"))]);
    assert!(text(&out).contains("no training data"), "{}", text(&out));
    // A CLIP file without the tower the config builds is refused naming the file and tensor.
    let clip = dir.join("clip.safetensors");
    let t = candle_core::Tensor::zeros(3, candle_core::DType::F32, &candle_core::Device::Cpu).unwrap();
    candle_core::safetensors::save(&std::collections::HashMap::from([("text_model.x".to_string(), t)]), &clip)
        .unwrap();
    let lerobot = dir.join("generated");
    write_dataset(
        &lerobot,
        &SyntheticSpec {
            episodes: 2,
            frames: 4,
            side: 16,
            cameras: vec!["wrist_top".into(), "wrist_bottom".into(), "overhead".into()],
            seed: 1,
        },
    )
    .unwrap();
    let out = train(
        &["--policy", "tiny"],
        &[("--dataset", &lerobot), ("--out", &dir.join("run")), ("--vision-weights", &clip)],
    );
    let said = text(&out);
    assert!(said.contains("clip.safetensors: no tensor `vision_model."), "{said}");
    if !candle_core::utils::cuda_is_available() {
        let out = train(&["--device", "cuda"], &[("--dataset", &dir), ("--out", &dir.join("run"))]);
        assert!(text(&out).contains("--features cuda"), "{}", text(&out));
    }
    let _ = std::fs::remove_dir_all(dir);
}
