//! Self-correction starts: the failure states the sim stages at reset, on real physics with the
//! arm on its brake. Each puts the loaf where the failure leaves it, at rest and clear of the
//! hand, and the arm at rest where the failure leaves the hand.

mod common;

use arm_control::{PandaKinematics, Vector7};
use common::{bread, run};
use mujoco_rs::prelude::*;
use sim::{Scene, World, WorldConfig};
use station_msgs::{StagedFailure, TaskVerdict};

fn loaf(w: &World) -> [f64; 3] {
    let m = w.model();
    let j = m.name_to_id(MjtObjBase::mjOBJ_JOINT, "bread_free").unwrap();
    let a = m.jnt_qposadr()[j] as usize;
    let q = w.data().qpos();
    [q[a], q[a + 1], q[a + 2]]
}

fn dist_xy(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[test]
fn every_staged_failure_leaves_the_loaf_at_rest_clear_of_the_hand_and_the_arm_where_it_says() {
    let kin = PandaKinematics::default();
    for failure in [StagedFailure::NoGrasp, StagedFailure::UnstableGrasp] {
        for seed in 0..6 {
            let mut w = bread(seed);
            let basket = w.body_pos("basket").unwrap();
            let before = loaf(&w);
            let s = w.stage(failure).expect("the bread scene stages it");
            let ctx = format!("{} seed {seed}: {s:?}", failure.label());
            // The arm is at the staged pose, at rest.
            assert_eq!(w.arm_q(), s.arm_q, "{ctx}");
            assert!(w.arm_dq().iter().all(|v| *v == 0.0), "{ctx}");
            let fk = kin.tcp_in_base(&Vector7::from_column_slice(&s.arm_q));
            assert!(
                (fk.translation.vector - s.flange.translation.vector).norm() < 1e-3,
                "{ctx}"
            );
            assert!(fk.rotation.angle_to(&s.flange.rotation) < 2e-3, "{ctx}");
            // Same seed, same stage: the seed's task config with the same staging.
            let mut again = bread(seed);
            assert_eq!(again.stage(failure).unwrap(), s, "{ctx}");

            let staged = loaf(&w);
            match failure {
                StagedFailure::NoGrasp => {
                    assert!(dist_xy(staged, before) > 0.03, "{ctx}");
                    // The hand is over where the loaf was, not where it is.
                    let f = s.flange.translation.vector;
                    assert!(f.z > 0.12, "{ctx}");
                }
                StagedFailure::UnstableGrasp => {
                    // Towards the basket, short of it; the hand up at carrying height.
                    assert!(staged[1] > before[1] + 0.005, "{ctx}");
                    assert!(staged[1] <= -0.01 + 1e-9, "{ctx}");
                    assert!(staged[1] < basket[1] - 0.2, "{ctx}");
                    assert!(s.flange.translation.z > 0.2, "{ctx}");
                }
                StagedFailure::Misalignment => unreachable!("not staged for bread"),
                StagedFailure::None => unreachable!(),
            }
            // Physics agrees: the loaf settles where it was put and nothing of the robot
            // touches it; the task is not done.
            let o = run(&mut w, 0.5);
            let settled = loaf(&w);
            assert!(dist_xy(settled, staged) < 0.01, "{ctx}: {settled:?}");
            assert!((settled[2] - staged[2]).abs() < 0.01, "{ctx}: {settled:?}");
            assert_eq!(o.in_hand, 0, "{ctx}: {o:?}");
            assert_eq!(o.verdict, TaskVerdict::NotYet as u32, "{ctx}: {o:?}");
        }
    }
}

#[test]
fn no_stage_leaves_the_seeds_start_and_what_cannot_be_staged_is_refused_by_name() {
    let mut w = bread(4);
    let q = w.arm_q();
    let before = loaf(&w);
    w.stage(StagedFailure::None).unwrap();
    assert_eq!((w.arm_q(), loaf(&w)), (q, before));

    let mut bottles = World::new(WorldConfig {
        scene: Scene::Bottles,
        seed: 1,
    })
    .unwrap();
    let e = bottles
        .stage(StagedFailure::NoGrasp)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bottles") && e.contains("no_grasp") && e.contains("bread"),
        "{e}"
    );
}
