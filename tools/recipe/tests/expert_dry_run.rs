//! The scripted expert played straight into the sim (no station): it puts the loaf in the basket
//! on seeds it was not tuned on, and its stream is a person's, not a planner's: late, uneven and
//! never still.

use recipe::expert::{self, BreadScene};
use sim_scene::rng::Rng;
use station_msgs::{TaskFailure, TaskVerdict};

#[test]
fn the_expert_puts_the_loaf_in_the_basket() {
    // Tuned on seeds 1000-1015.
    for seed in [3000, 3001] {
        let scene = BreadScene::of_seed(seed).unwrap();
        let plan = expert::bread(&scene, &mut Rng::stream(seed, 1));
        let o = recipe::rig::dry_run(
            sim::Scene::Bread,
            seed,
            station_msgs::StagedFailure::None,
            &plan,
        )
        .unwrap();
        assert_eq!(
            (o.verdict, o.failure),
            (TaskVerdict::Succeeded as u32, TaskFailure::None as u32),
            "seed {seed}: {o:?}"
        );
        assert!(o.max_lift_m > 0.1 && o.impact_speed_m_s < 1.0, "{o:?}");
    }
}

#[test]
fn the_expert_is_imprecise_like_a_person() {
    let scene = BreadScene::of_seed(3002).unwrap();
    let a = expert::bread(&scene, &mut Rng::stream(3002, 1));
    let b = expert::bread(&scene, &mut Rng::stream(3002, 2));
    // Two episodes of the same scene: other timings, other waypoints (by millimetres).
    let (ta, tb) = (a.duration_s(), b.duration_s());
    assert!((ta - tb).abs() > 0.1, "{ta} {tb}");
    let grasp = |p: &expert::Plan| p.keys[3].ee.translation.vector;
    let d = (grasp(&a) - grasp(&b)).norm();
    assert!(d > 1e-4 && d < 0.01, "the grasps differ by {d} m");
    // It waits before moving, and its stream trembles while it holds.
    assert!(a.keys[1].t_s > 0.25, "{:?}", a.keys[1].t_s);
    let frames = a.script(30.0, &mut Rng::new(7));
    let held: Vec<f64> = frames
        .iter()
        .take(6)
        .map(|f| f.ee_target_in_base.unwrap().position_m[2])
        .collect();
    let spread = held.iter().cloned().fold(f64::MIN, f64::max)
        - held.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread > 1e-5 && spread < 1e-3, "tremor {spread} m");
    assert!((frames.last().unwrap().t_s - ta).abs() < 1.0 / 30.0 + 1e-9);
}

#[test]
fn the_expert_recovers_from_each_failure_the_sim_stages() {
    use station_msgs::StagedFailure;
    for failure in [StagedFailure::NoGrasp, StagedFailure::UnstableGrasp] {
        for seed in [3000, 3001] {
            let scene = BreadScene::of_staged(seed, failure).unwrap();
            // The operator starts where the failure left the hand, the loaf where it left it.
            let unstaged = BreadScene::of_seed(seed).unwrap();
            let moved = ((scene.loaf[0] - unstaged.loaf[0]).powi(2)
                + (scene.loaf[1] - unstaged.loaf[1]).powi(2))
            .sqrt();
            assert!(moved > 0.005, "{} seed {seed}: {moved}", failure.label());
            assert!(
                (scene.ee_start.translation.vector - unstaged.ee_start.translation.vector).norm()
                    > 0.05,
                "{} seed {seed}",
                failure.label()
            );
            let plan = expert::bread(&scene, &mut Rng::stream(seed, 1));
            let o = recipe::rig::dry_run(sim::Scene::Bread, seed, failure, &plan).unwrap();
            assert_eq!(
                (o.verdict, o.failure),
                (TaskVerdict::Succeeded as u32, TaskFailure::None as u32),
                "{} seed {seed}: {o:?}",
                failure.label()
            );
        }
    }
    let e = BreadScene::of_staged(3000, StagedFailure::Misalignment).unwrap_err();
    assert!(format!("{e:#}").contains("misalignment"), "{e:#}");
}
