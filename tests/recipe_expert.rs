//! The scripted expert through the live station under the orchestrator (`recipe expert
//! --record`): its stream goes through teleop's scripted source, the executor and the
//! controllers to the paced sim; its episode button starts and stops the recording; the sim's
//! measurement becomes the label. The recorded episode is a complete, labelled demonstration
//! with the sim's outcome in its metadata and the three cameras in its file.

use episode_store::{FileStatus, Label, Store};
use station_tests::*;
use std::process::Command;

// A slow suite: see the README's "Run the tests". Under full load of both cores the recorder can
// drop a camera frame (counted, so the assertion below fails), so CI does not run it.
/// `recipe expert --episodes 1 --seed 4000 --record` with `extra` arguments: the tool's output
/// and the recorded episode's metadata.
fn record_one(extra: &[&str]) -> (String, episode_store::EpisodeMeta) {
    for b in [
        "sim",
        "arm",
        "hand",
        "executor",
        "teleop",
        "camera",
        "recorder",
        "orchestrator",
    ] {
        let _ = bin(b);
    }
    let out = std::env::temp_dir().join(format!(
        "recipe-expert-{}-{}",
        std::process::id(),
        extra.join("-")
    ));
    let _ = std::fs::remove_dir_all(&out);
    let run = Command::new(bin("recipe"))
        .args([
            "expert",
            "--episodes",
            "1",
            "--seed",
            "4000",
            "--record",
            "--out",
        ])
        .arg(&out)
        .args(extra)
        .output()
        .unwrap();
    let text = output_text(&run);
    assert!(run.status.success(), "{text}");
    let store = Store::open(&out.join("episodes")).unwrap();
    let meta = store.load(1).unwrap();
    let _ = std::fs::remove_dir_all(&out);
    (text, meta)
}

// About half a minute, alone (.config/nextest.toml).
#[test]
fn a_recorded_expert_episode_is_a_labelled_success() {
    let (text, meta) = record_one(&[]);
    assert!(text.contains("seed 4000: success"), "{text}");
    assert!(text.contains("1/1 = 100.0 %"), "{text}");
    assert_eq!(meta.status, FileStatus::Complete, "{meta:?}");
    assert_eq!(
        (
            meta.task.as_str(),
            meta.operator.as_str(),
            meta.kind.as_str()
        ),
        ("bread", "scripted-expert", "demonstration")
    );
    assert_eq!(meta.staged_failure, None);
    assert_eq!(
        (meta.label, meta.label_note.as_str()),
        (Label::Success, "sim: succeeded")
    );
    assert_eq!(
        (meta.scene.as_deref(), meta.sim_seed),
        (Some("bread"), Some(4000))
    );
    let judged = meta.sim_outcome.as_ref().expect("the sim's outcome");
    assert!(judged.succeeded(), "{judged:?}");
    assert_eq!(meta.total_lost(), 0, "{:?}", meta.samples_lost);
    for camera in ["wrist_top", "wrist_bottom", "overhead"] {
        let n = meta.messages[&format!("camera/{camera}/frame/v1")];
        // 15 Hz over an episode of about 20 s.
        assert!(n > 150, "{camera}: {n} frames");
    }
    assert!(
        meta.messages["teleop/command/v2"] > 500,
        "{:?}",
        meta.messages
    );
}

/// The sim stages a missed grasp at the start; the expert recovers; the recording is a
/// self-correction episode that names its failure, labelled by the sim.
#[test]
fn a_recorded_self_correction_names_its_staged_failure() {
    let (text, meta) = record_one(&["--stage", "no_grasp"]);
    assert!(text.contains("seed 4000: success"), "{text}");
    assert_eq!(meta.status, FileStatus::Complete, "{meta:?}");
    assert_eq!(
        (meta.kind.as_str(), meta.staged_failure.as_deref()),
        ("self_correction", Some("no_grasp"))
    );
    assert_eq!(
        (meta.label, meta.label_note.as_str()),
        (Label::Success, "sim: succeeded")
    );
    assert_eq!(meta.total_lost(), 0, "{:?}", meta.samples_lost);
}
