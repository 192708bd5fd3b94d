//! The bottle expert played straight into the sim (no station): the bottle, pinched by its neck,
//! swings upright from the pinch and goes into a slot no bottle took, standing.

use recipe::bottles::{self, BottlesScene};
use sim_scene::rng::Rng;
use station_msgs::{StagedFailure, TaskFailure, TaskVerdict};

#[test]
fn the_expert_stands_the_bottle_in_a_free_slot() {
    // Tuned on seeds 1000-1011.
    for seed in [3000, 3001] {
        let scene = BottlesScene::of_seed(seed).unwrap();
        let plan = bottles::bottles(&scene, &mut Rng::stream(seed, 1));
        // Upright from the pinch before it reaches the rack.
        let mut hung_upright = false;
        let (o, _) = recipe::rig::dry_run_watched(
            sim::Scene::Bottles,
            seed,
            StagedFailure::None,
            &plan,
            |_, w| {
                let p = w.body_pos("bottle").unwrap();
                let m = w.model();
                let b = m
                    .name_to_id(mujoco_rs::prelude::MjtObjBase::mjOBJ_BODY, "bottle")
                    .unwrap();
                hung_upright |= p[2] > 0.25 && w.data().xmat()[b][8] > 0.95;
            },
        )
        .unwrap();
        assert_eq!(
            (o.verdict, o.failure, o.in_target, o.in_hand),
            (
                TaskVerdict::Succeeded as u32,
                TaskFailure::None as u32,
                1,
                0
            ),
            "seed {seed}: {o:?}"
        );
        assert!(
            hung_upright,
            "seed {seed}: never hung upright from the pinch"
        );
        // In the slot the expert chose (a free one).
        let d = (o.object_pos_m[0] - scene.slot[0]).hypot(o.object_pos_m[1] - scene.slot[1]);
        assert!(d < 0.01, "seed {seed}: {d} m from the slot's centre");
    }
}

#[test]
fn the_expert_takes_a_free_slot_and_is_imprecise_like_a_person() {
    let scene = BottlesScene::of_seed(3002).unwrap();
    let a = bottles::bottles(&scene, &mut Rng::stream(3002, 1));
    let b = bottles::bottles(&scene, &mut Rng::stream(3002, 2));
    assert!((a.duration_s() - b.duration_s()).abs() > 0.1);
    let grasp = |p: &recipe::expert::Plan| p.keys[3].ee.translation.vector;
    let d = (grasp(&a) - grasp(&b)).norm();
    assert!(d > 1e-4 && d < 0.01, "the grasps differ by {d} m");
    // The chosen slot has no occupant standing in it.
    let world = sim::World::new(sim::WorldConfig {
        scene: sim::Scene::Bottles,
        seed: 3002,
    })
    .unwrap();
    for i in 0..4 {
        let o = world.body_pos(&format!("occupant_{i}")).unwrap();
        let standing_in_it =
            (o[0] - scene.slot[0]).hypot(o[1] - scene.slot[1]) < 0.01 && o[2] > 0.0;
        assert!(!standing_in_it, "slot {i} is taken");
    }
}
