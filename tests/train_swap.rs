//! The learning loop's last hand-off: `train` on a small generated dataset for 200 steps lowers
//! the training loss, writes a checkpoint that `policy-checkpoint check` accepts, and `orchestrator
//! swap` brings it live in place of the untrained policy of a running station.

use station_tests::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

const START: Duration = Duration::from_secs(60);

/// The tiny policy at 32 x 32 pixels: the structure of the station's, trained in seconds.
fn small_policy_file(dir: &Path) -> PathBuf {
    let mut p = policy_model::PolicyConfig::tiny();
    p.name = "tiny32".into();
    p.vision.image_size = 32;
    p.vision.patch_size = 8;
    p.image.out_size = 32;
    let path = dir.join("tiny32.json");
    std::fs::write(&path, p.to_json()).unwrap();
    path
}

#[derive(serde::Deserialize)]
struct Logged {
    step: u64,
    loss: f64,
    val_loss: Option<f64>,
}

#[test]
fn a_policy_trained_for_200_steps_passes_the_check_and_swaps_in() {
    for b in ["policy", "policy-checkpoint", "train", "orchestrator", "test-executor"] {
        let _ = bin(b);
    }
    let cameras: Vec<TestCamera> = ["wrist_top", "wrist_bottom", "overhead"]
        .into_iter()
        .map(|c| TestCamera::new(c, 96, 96, 15.0))
        .collect();
    let station = TestStation::with_station_fields(&cameras, "ready_timeout_ms = 60000\n");
    let dataset = station.dir.join("dataset");
    train::synthetic::write_dataset(
        &dataset,
        &train::synthetic::SyntheticSpec {
            episodes: 5,
            frames: 40,
            side: 48,
            cameras: vec!["wrist_top".into(), "wrist_bottom".into(), "overhead".into()],
            seed: 1,
        },
    )
    .unwrap();
    let run = station.dir.join("run");
    let out = Command::new(bin("train"))
        .arg("--dataset")
        .arg(&dataset)
        .arg("--out")
        .arg(&run)
        .arg("--policy")
        .arg(small_policy_file(&station.dir))
        // lr 2e-3: a run this short must show learning (the recipe's 3e-4 over 200 steps moves
        // the loss from 1.03 to 0.92; lerobot's own UNet of this size at 1e-3 ends at 0.77).
        .args(["--steps", "200", "--batch-size", "8", "--warmup-steps", "10", "--lr", "2e-3"])
        .args(["--val-every", "100", "--save-every", "100", "--log-every", "10"])
        .output()
        .expect("train runs");
    assert!(out.status.success(), "{}", output_text(&out));
    let log: Vec<Logged> = std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(log.last().map(|l| l.step), Some(200));
    // Each entry is the mean loss of the steps since the one before.
    let (first, last) = (log[0].loss, log[log.len() - 1].loss);
    eprintln!("train loss (mean of 10 steps) {first:.4} at step 10 -> {last:.4} at step 200");
    // Here (seeded, so the same each run on one machine): 1.05 -> 0.83.
    assert!(last < 0.9 * first, "the loss went from {first} to {last}");
    let val: Vec<f64> = log.iter().filter_map(|l| l.val_loss).collect();
    assert_eq!(val.len(), 2, "validation at steps 100 and 200");

    let checkpoint = run.join("checkpoints").join("000200");
    let check = Command::new(bin("policy-checkpoint"))
        .arg("check")
        .arg(&checkpoint)
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", output_text(&check));
    assert!(
        String::from_utf8_lossy(&check.stdout).contains("tiny32-trained@"),
        "{}",
        output_text(&check)
    );

    // A station serving the untrained tiny policy swaps to the trained one.
    let live = station.dir.join("live");
    init_tiny_checkpoint(&bin("policy-checkpoint"), &live, 1).unwrap();
    add_policy_and_holding_executor(&station, "live");
    let orch = station.up();
    let ipc = station.node("train_swap_test");
    wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    let out = Command::new(bin("orchestrator"))
        .args(["swap", "policy"])
        .arg(&checkpoint)
        .args(["--timeout-s", "60", "--station"])
        .arg(&station.file)
        .output()
        .expect("orchestrator swap runs");
    assert!(out.status.success(), "{}\n{}", output_text(&out), orch.log());
    let after = wait_status(&ipc, Duration::from_secs(2), |_| true).unwrap();
    assert_eq!(after.policy.live_instance, 2);
    assert_eq!(
        after.policy.checkpoint.as_str(),
        checkpoint.display().to_string()
    );
}
