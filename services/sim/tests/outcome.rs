//! The sim's judgement of the bread task on real physics (no processes): the loaf is put where
//! an operator would leave it and the world is stepped with the arm on its brake.

mod common;

use common::{bread, run};
use mujoco_rs::prelude::*;
use sim::{Scene, World, WorldConfig};
use station_msgs::{SimTaskOutcome, TaskFailure, TaskVerdict};

/// Puts the loaf's centre at `pos` (at rest, level, its length along x) and steps `seconds`.
fn put_loaf_and_run(w: &mut World, pos: [f64; 3], seconds: f64) -> SimTaskOutcome {
    let m = w.model();
    let j = m.name_to_id(MjtObjBase::mjOBJ_JOINT, "bread_free").unwrap();
    let (a, d) = (m.jnt_qposadr()[j] as usize, m.jnt_dofadr()[j] as usize);
    let data = w.data_mut();
    data.qpos_mut()[a..a + 7].copy_from_slice(&[pos[0], pos[1], pos[2], 1.0, 0.0, 0.0, 0.0]);
    data.qvel_mut()[d..d + 6].fill(0.0);
    run(w, seconds)
}

fn basket(w: &World) -> [f64; 3] {
    w.body_pos("basket").unwrap()
}

fn failure(o: &SimTaskOutcome) -> TaskFailure {
    TaskFailure::from_code(o.failure).unwrap()
}

#[test]
fn a_loaf_nobody_touched_is_no_grasp() {
    let mut w = bread(3);
    let o = run(&mut w, 0.5);
    assert_eq!(o.verdict, TaskVerdict::NotYet as u32);
    assert_eq!(failure(&o), TaskFailure::NoGrasp, "{o:?}");
    assert_eq!((o.in_target, o.in_hand, o.seed), (0, 0, 3));
    assert_eq!(o.scene.as_str(), "bread");
    assert!(o.max_lift_m < 0.005, "{o:?}");
}

#[test]
fn a_loaf_set_down_in_the_basket_is_a_success() {
    let mut w = bread(3);
    let b = basket(&w);
    // The basket's floor is 1 cm thick, the loaf's underside 4 cm below its centre: 1.5 cm above
    // the floor, as a hand lets go of it.
    let o = put_loaf_and_run(&mut w, [b[0], b[1], b[2] + 0.065], 1.5);
    assert_eq!(o.verdict, TaskVerdict::Succeeded as u32, "{o:?}");
    assert_eq!(failure(&o), TaskFailure::None);
    assert_eq!(o.in_target, 1);
    assert!(
        o.impact_speed_m_s > 0.2 && o.impact_speed_m_s < 1.0,
        "{o:?}"
    );
}

#[test]
fn a_loaf_dropped_into_the_basket_from_high_up_lands_rough() {
    let mut w = bread(3);
    let b = basket(&w);
    let o = put_loaf_and_run(&mut w, [b[0], b[1], b[2] + 0.45], 2.0);
    assert_eq!(o.verdict, TaskVerdict::NotYet as u32, "{o:?}");
    assert_eq!(failure(&o), TaskFailure::RoughPlacement, "{o:?}");
    assert_eq!(o.in_target, 1);
    // A 40 cm fall: about 2.8 m/s.
    assert!(o.impact_speed_m_s > 2.0, "{o:?}");
}

#[test]
fn a_loaf_lost_away_from_the_basket_is_an_unstable_grasp() {
    let mut w = bread(3);
    let m = w.model();
    let j = m.name_to_id(MjtObjBase::mjOBJ_JOINT, "bread_free").unwrap();
    let a = m.jnt_qposadr()[j] as usize;
    let q = w.data().qpos();
    let start = [q[a], q[a + 1], q[a + 2]];
    // Lifted 12 cm where it lay and let fall back onto the table.
    let o = put_loaf_and_run(&mut w, [start[0], start[1], start[2] + 0.12], 1.5);
    assert_eq!(failure(&o), TaskFailure::UnstableGrasp, "{o:?}");
    assert!(o.max_lift_m > 0.1, "{o:?}");
    assert_eq!(o.in_target, 0);
}

#[test]
fn scenes_without_a_judged_task_say_so() {
    let mut w = World::new(WorldConfig {
        scene: Scene::Table,
        seed: 0,
    })
    .unwrap();
    let o = run(&mut w, 0.01);
    assert_eq!(o.verdict, TaskVerdict::NoTask as u32);
}
