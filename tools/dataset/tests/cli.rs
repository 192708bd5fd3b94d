//! The `dataset` CLI on a folder of episode metadata made here.

use episode_store::{EpisodeMeta, FileStatus, Label, Store};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dataset-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn episode(index: u32, task: &str, kind: &str, label: Label, seed: u64) -> EpisodeMeta {
    EpisodeMeta {
        scene: Some(task.into()),
        sim_seed: Some(seed),
        operator: "ana".into(),
        kind: kind.into(),
        label,
        status: FileStatus::Complete,
        ended_unix_ns: Some(1_000_000_000 * index as u64 + 60_000_000_000),
        messages: BTreeMap::from([("arm/state/v1".to_string(), 60_000)]),
        bytes: 1_000_000,
        ..EpisodeMeta::recording(index, "t", task, 1_000_000_000 * index as u64, 0)
    }
}

fn dataset(dir: &std::path::Path, args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dataset"))
        .arg("--dir")
        .arg(dir)
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

#[test]
fn stats_curation_advice_resets_and_split() {
    let dir = temp_dir("all");
    let store = Store::open(&dir).unwrap();
    // Bread: 4 demonstrations on two seeds (3 successes, 1 failure), then 2 rollouts.
    store
        .save(&episode(1, "bread", "demonstration", Label::Success, 1))
        .unwrap();
    store
        .save(&episode(2, "bread", "demonstration", Label::Success, 1))
        .unwrap();
    store
        .save(&episode(3, "bread", "demonstration", Label::Failure, 2))
        .unwrap();
    store
        .save(&episode(4, "bread", "demonstration", Label::Success, 2))
        .unwrap();
    store
        .save(&episode(5, "bread", "policy_rollout", Label::Failure, 2))
        .unwrap();
    store
        .save(&episode(6, "bread", "policy_rollout", Label::Success, 2))
        .unwrap();
    let mut cut = episode(7, "battery", "demonstration", Label::Success, 9);
    cut.status = FileStatus::Interrupted;
    store.save(&cut).unwrap();

    // The collector cannot curate their own episode; another person can.
    let (ok, text) = dataset(
        &dir,
        &["curate", "2", "remove", "--curator", "ana", "--reason", "x"],
    );
    assert!(!ok && text.contains("another person curates"), "{text}");
    let (ok, text) = dataset(&dir, &["curate", "2", "remove", "--curator", "ben"]);
    assert!(!ok && text.contains("needs a reason"), "{text}");
    let (ok, text) = dataset(
        &dir,
        &[
            "curate",
            "2",
            "remove",
            "--curator",
            "ben",
            "--reason",
            "bread dropped on the rim",
        ],
    );
    assert!(ok, "{text}");
    assert_eq!(store.load(2).unwrap().curation.unwrap().curator, "ben");

    let (ok, text) = dataset(&dir, &["stats", "--json"]);
    assert!(ok, "{text}");
    let stats: serde_json::Value = serde_json::from_str(&text).unwrap();
    let bread = &stats["bread"];
    assert_eq!(bread["episodes"], 6);
    assert_eq!(bread["success"], 4, "3 demonstrations and a rollout");
    assert_eq!(bread["filtered"], 1, "episode 2, removed by the curator");
    assert_eq!(bread["task_configs"], 2, "seeds 1 and 2");
    assert_eq!(bread["rollout_successes"], 1);
    assert_eq!(stats["battery"]["filtered"], 1, "interrupted");
    let (_, table) = dataset(&dir, &["stats"]);
    assert!(
        table.contains("| bread | 6 | 4 | 1 | 3 | 2 | 4 / 0 / 2 | 50.0 % (1 of 2) |"),
        "{table}"
    );

    // Seed 2 has 2 collected episodes (rollouts do not count): 2 more at a config size of 4.
    let (_, text) = dataset(&dir, &["advise", "bread", "--per-config", "4"]);
    assert!(
        text.contains("2 episodes on config \"bread seed 2\"") && text.contains("after 2 more"),
        "{text}"
    );
    let (_, text) = dataset(&dir, &["advise", "bread", "--per-config", "2"]);
    assert!(text.contains("change the task config"), "{text}");

    let (_, text) = dataset(&dir, &["resets"]);
    assert!(
        text.contains("episode 5: task bread config \"bread seed 2\""),
        "{text}"
    );
    assert!(!text.contains("episode 6"), "{text}");

    // Training data: successes that are complete and kept: 1, 4, 6 (2 removed, 7 cut).
    let (ok, text) = dataset(&dir, &["split", "--validation", "0.34", "--seed", "3"]);
    assert!(ok, "{text}");
    let s: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut all: Vec<u64> = s["train"]
        .as_array()
        .unwrap()
        .iter()
        .chain(s["validation"].as_array().unwrap())
        .map(|v| v.as_u64().unwrap())
        .collect();
    all.sort_unstable();
    assert_eq!(all, [1, 4, 6]);
    assert_eq!(s["validation"].as_array().unwrap().len(), 1);
    let (_, again) = dataset(&dir, &["split", "--validation", "0.34", "--seed", "3"]);
    assert_eq!(text, again, "a seed gives the same split");

    let (ok, text) = dataset(&dir, &["label", "3", "success", "--note", "relabelled"]);
    assert!(ok, "{text}");
    assert_eq!(store.load(3).unwrap().label, Label::Success);
    let (_, text) = dataset(&dir, &["list"]);
    assert!(
        text.lines().count() == 8 && text.contains("removed (ben)"),
        "{text}"
    );
    let (ok, text) = dataset(&dir, &["show", "9"]);
    assert!(!ok && text.contains("no episode 9"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
