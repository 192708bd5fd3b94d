//! `recipe run` end to end at a toy budget: two recorded expert demonstrations, the curator,
//! training stopped after two steps and resumed by running the same command again, the trained
//! checkpoint hot-swapped into a live station for one evaluation episode, and the paper's table.

use station_tests::*;
use std::process::Command;

// A slow suite (about 2 min with both cores): see the README's "Run the tests".
#[test]
#[ignore = "recipe suite: --run-ignored ignored-only (README, Run the tests)"]
fn a_stopped_recipe_run_goes_on_where_it_stopped_and_ends_in_the_table() {
    for b in [
        "sim",
        "arm",
        "hand",
        "executor",
        "teleop",
        "camera",
        "recorder",
        "policy",
        "orchestrator",
        "station-cmd",
        "train",
    ] {
        let _ = bin(b);
    }
    let out = std::env::temp_dir().join(format!("recipe-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = |extra: &[&str]| {
        let o = Command::new(bin("recipe"))
            .args([
                "run",
                "--demos",
                "2",
                "--seed",
                "5000",
                "--image-size",
                "32",
            ])
            .args(["--steps", "4", "--batch-size", "2", "--eval-episodes", "1"])
            .args(["--seconds", "5", "--start-checkpoint"])
            .arg(repo_root().join("configs/policies/tiny-untrained"))
            .arg("--out")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        let text = output_text(&o);
        assert!(o.status.success(), "{text}");
        text
    };
    let first = run(&["--train-stop-after", "2"]);
    assert!(first.contains("collected: 2/2 = 100.0 %"), "{first}");
    assert!(first.contains("curated: 2 kept"), "{first}");
    assert!(first.contains("training stopped before step 4"), "{first}");
    assert!(out.join("train/checkpoints/000002").is_dir(), "{first}");

    let second = run(&[]);
    // Nothing collected twice: the two seeds were done.
    assert!(!second.contains("seed 5000: success"), "{second}");
    assert!(second.contains("training: resuming at step 2"), "{second}");
    assert!(out.join("train/checkpoints/000004").is_dir(), "{second}");
    assert!(second.contains("seed 900000: "), "{second}");
    let table = second
        .lines()
        .find(|l| l.starts_with("| bread |"))
        .unwrap_or_else(|| panic!("no table row: {second}"));
    assert!(table.contains("| 2 (2 / 0) | tiny, 32 px | 4 |"), "{table}");
    let _ = std::fs::remove_dir_all(&out);
}
