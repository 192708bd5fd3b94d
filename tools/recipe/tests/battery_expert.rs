//! The battery expert played straight into the sim (no station): it picks the cell, lets it
//! down onto the slot's latches, and only its final push seats it; a stage the sim cannot set up
//! for the battery is refused by name.

use recipe::battery::{self, BatteryScene};
use sim_scene::rng::Rng;
use station_msgs::{SimTaskOutcome, StagedFailure, TaskFailure, TaskVerdict};

#[test]
fn the_expert_inserts_the_cell_and_its_final_push_seats_it() {
    // Tuned on seeds 1000-1007.
    for seed in [3000, 3001] {
        let scene = BatteryScene::of_seed(seed).unwrap();
        let plan = battery::battery(&scene, &mut Rng::stream(seed, 1));
        // The failure the sim would report at each second of the episode.
        let mut seen = Vec::new();
        let mut next = 0.0;
        let (o, _) = recipe::rig::dry_run_watched(
            sim::Scene::Battery,
            seed,
            StagedFailure::None,
            &plan,
            |t, w| {
                if t >= next {
                    next += 0.5;
                    let mut now = SimTaskOutcome::default();
                    w.task_outcome(&mut now);
                    seen.push(TaskFailure::from_code(now.failure).unwrap());
                }
            },
        )
        .unwrap();
        assert_eq!(
            (o.verdict, o.failure, o.in_hand),
            (TaskVerdict::Succeeded as u32, TaskFailure::None as u32, 0),
            "seed {seed}: {o:?}"
        );
        // Held (lifted), then let go onto the latches (not yet seated), then pushed home.
        let first = |f: TaskFailure| seen.iter().position(|&s| s == f);
        let held = first(TaskFailure::NotReleased).expect("carried in the hand");
        let on_latches = first(TaskFailure::NotSeated).expect("resting on the latches");
        let home = first(TaskFailure::None).expect("seated");
        assert!(held < on_latches && on_latches < home, "{seen:?}");
        assert!(o.max_lift_m > 0.05, "{o:?}");
    }
}

#[test]
fn two_episodes_of_one_scene_differ_like_a_persons() {
    let scene = BatteryScene::of_seed(3002).unwrap();
    let a = battery::battery(&scene, &mut Rng::stream(3002, 1));
    let b = battery::battery(&scene, &mut Rng::stream(3002, 2));
    assert!((a.duration_s() - b.duration_s()).abs() > 0.1);
    let grasp = |p: &recipe::expert::Plan| p.keys[3].ee.translation.vector;
    let d = (grasp(&a) - grasp(&b)).norm();
    // A careful operator: the pinch is placed to a couple of millimetres.
    assert!(d > 1e-4 && d < 0.004, "the grasps differ by {d} m");
}
