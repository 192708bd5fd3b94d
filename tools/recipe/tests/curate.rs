//! The run's curator: of the labelled successes it keeps the clean ones and removes a recording
//! with lost samples and a success that nearly failed; failures and curated episodes are left.

use episode_store::{EpisodeMeta, FileStatus, Label, SimOutcomeRecord, Store};

fn episode(store: &Store, index: u32, label: Label, impact: f64, lost: u64) {
    let mut m = EpisodeMeta::recording(index, "recipe", "bread", 0, 0);
    m.operator = recipe::runs::EXPERT.into();
    m.status = FileStatus::Complete;
    m.label = label;
    m.sim_outcome = Some(SimOutcomeRecord {
        verdict: if label == Label::Success {
            "succeeded"
        } else {
            "not_yet"
        }
        .into(),
        failure: None,
        sim_step: 20_000,
        object_pos_m: [0.5, 0.3, 0.05],
        max_lift_m: 0.17,
        impact_speed_m_s: impact,
    });
    if lost > 0 {
        m.samples_lost
            .insert("camera/overhead/frame/v1".into(), lost);
    }
    store.save(&m).unwrap();
}

#[test]
fn the_curator_keeps_clean_successes_only() {
    let dir = std::env::temp_dir().join(format!("recipe-curate-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let store = Store::open(&dir).unwrap();
    episode(&store, 1, Label::Success, 0.7, 0);
    episode(&store, 2, Label::Success, 0.95, 0);
    episode(&store, 3, Label::Success, 0.7, 3);
    episode(&store, 4, Label::Failure, 0.7, 0);
    assert_eq!(recipe::runs::curate(&dir).unwrap(), (1, 2));
    let c = |i| store.load(i).unwrap().curation;
    let kept = c(1).unwrap();
    assert!(kept.kept && kept.curator == recipe::runs::CURATOR);
    let near = c(2).unwrap();
    assert!(
        !near.kept && near.reason.contains("ambiguous completion"),
        "{near:?}"
    );
    let lossy = c(3).unwrap();
    assert!(
        !lossy.kept && lossy.reason.contains("lost 3 samples"),
        "{lossy:?}"
    );
    assert_eq!(c(4), None, "a failure is no training data to curate");
    // Run again: the decisions stand.
    assert_eq!(recipe::runs::curate(&dir).unwrap(), (1, 2));
    let _ = std::fs::remove_dir_all(&dir);
}
