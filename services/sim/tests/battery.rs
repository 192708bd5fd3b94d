//! The sim's judgement of the battery task on real physics (no processes): the cell is put where
//! an operator's hand would leave it, pushed as the hand would push it, and the world is stepped
//! with the arm on its brake.

mod common;

use common::{run, scene};
use mujoco_rs::prelude::*;
use sim::{Scene, World};
use station_msgs::{SimTaskOutcome, TaskFailure, TaskVerdict};

const SEED: u64 = 11;

/// The cell's free joint: (qpos, qvel) addresses.
fn cell(w: &World) -> (usize, usize) {
    let m = w.model();
    let j = m
        .name_to_id(MjtObjBase::mjOBJ_JOINT, "battery_free")
        .unwrap();
    (m.jnt_qposadr()[j] as usize, m.jnt_dofadr()[j] as usize)
}

/// Puts the cell's centre at `pos`, at rest, its length along the world's y (the slot's) when
/// `along_slot`, else along x (as it lies at the start).
fn put_cell(w: &mut World, pos: [f64; 3], along_slot: bool) {
    let (a, d) = cell(w);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let quat = if along_slot {
        [h, 0.0, 0.0, h]
    } else {
        [1.0, 0.0, 0.0, 0.0]
    };
    let data = w.data_mut();
    data.qpos_mut()[a..a + 3].copy_from_slice(&pos);
    data.qpos_mut()[a + 3..a + 7].copy_from_slice(&quat);
    data.qvel_mut()[d..d + 6].fill(0.0);
}

/// A downward push on the cell of `newtons` for `seconds` (a hand's final punch), then none.
fn push(w: &mut World, newtons: f64, seconds: f64) -> SimTaskOutcome {
    let b = w
        .model()
        .name_to_id(MjtObjBase::mjOBJ_BODY, "battery")
        .unwrap();
    w.data_mut().xfrc_applied_mut()[b] = [0.0, 0.0, -newtons, 0.0, 0.0, 0.0];
    let o = run(w, seconds);
    w.data_mut().xfrc_applied_mut()[b] = [0.0; 6];
    o
}

fn holder(w: &World) -> [f64; 3] {
    w.body_pos("holder").unwrap()
}

fn failure(o: &SimTaskOutcome) -> TaskFailure {
    TaskFailure::from_code(o.failure).unwrap()
}

/// The cell carried up out of its start (as a hand lifts it over the holder's walls), then set
/// down 2 mm above the latches, along the slot, and let settle there.
fn set_on_the_latches(w: &mut World) -> SimTaskOutcome {
    let h = holder(w);
    put_cell(w, [h[0], h[1], h[2] + 0.08], true);
    run(w, 0.002);
    put_cell(w, [h[0], h[1], h[2] + 0.0305], true);
    run(w, 1.0)
}

#[test]
fn a_cell_nobody_touched_is_no_grasp() {
    let mut w = scene(Scene::Battery, SEED);
    let o = run(&mut w, 0.5);
    assert_eq!(o.verdict, TaskVerdict::NotYet as u32);
    assert_eq!(failure(&o), TaskFailure::NoGrasp, "{o:?}");
    assert_eq!(o.scene.as_str(), "battery");
    assert_eq!((o.in_target, o.in_hand), (0, 0));
}

#[test]
fn a_cell_set_in_the_slot_rests_on_the_latches_until_it_is_pushed_home() {
    let mut w = scene(Scene::Battery, SEED);
    let h = holder(&w);
    let o = set_on_the_latches(&mut w);
    assert_eq!(failure(&o), TaskFailure::NotSeated, "{o:?}");
    // Held up by the latches: its centre 2.86 cm over the holder, 1.36 cm above a seated one's.
    let above = o.object_pos_m[2] - h[2];
    assert!(above > 0.027 && above < 0.030, "{above} {o:?}");
    // Its own weight (0.23 N) and a push of 1 N do not pass the latches (1.3 N did not either,
    // 1.6 N did, when this test was written) ...
    let o = push(&mut w, 1.0, 0.3);
    assert_eq!(failure(&o), TaskFailure::NotSeated, "{o:?}");
    let o = run(&mut w, 0.5);
    assert_eq!(failure(&o), TaskFailure::NotSeated, "{o:?}");
    // ... a punch does, and the latches keep the cell in.
    push(&mut w, 4.0, 0.1);
    let o = run(&mut w, 1.0);
    assert_eq!(o.verdict, TaskVerdict::Succeeded as u32, "{o:?}");
    assert_eq!(
        (failure(&o), o.in_target, o.in_hand),
        (TaskFailure::None, 1, 0)
    );
    let seated = o.object_pos_m[2] - h[2];
    assert!(seated > 0.0145 && seated < 0.0155, "{seated} {o:?}");
    // Pulled up by 0.5 N (twice its weight) it rises only to the latches' underside, 2.35 cm up
    // ...
    let o = push(&mut w, -0.5, 0.5);
    let held_at = o.object_pos_m[2] - h[2];
    assert!(held_at > 0.02 && held_at < 0.0235, "{held_at} {o:?}");
    // ... and let go, it is home again.
    let o = run(&mut w, 0.5);
    assert_eq!(o.verdict, TaskVerdict::Succeeded as u32, "{o:?}");
}

#[test]
fn a_cell_let_go_across_the_holder_is_a_misalignment() {
    let mut w = scene(Scene::Battery, SEED);
    let h = holder(&w);
    put_cell(&mut w, [h[0], h[1], h[2] + 0.08], false);
    run(&mut w, 0.002);
    // Across the slot (along x), on the walls' tops.
    put_cell(&mut w, [h[0], h[1], h[2] + 0.041], false);
    let o = run(&mut w, 1.5);
    assert_eq!(failure(&o), TaskFailure::Misalignment, "{o:?}");
    assert_eq!(o.in_target, 0);
}

#[test]
fn a_cell_dropped_away_from_the_holder_is_an_unstable_grasp() {
    let mut w = scene(Scene::Battery, SEED);
    let (a, _) = cell(&w);
    let q = w.data().qpos();
    let start = [q[a], q[a + 1], q[a + 2]];
    put_cell(&mut w, [start[0], start[1], start[2] + 0.1], false);
    let o = run(&mut w, 1.5);
    assert_eq!(failure(&o), TaskFailure::UnstableGrasp, "{o:?}");
    assert!(o.max_lift_m > 0.09, "{o:?}");
}

