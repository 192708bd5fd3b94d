//! The sim's judgement of the bottle task on real physics (no processes): the seed's rack with
//! its taken slots, the bottle put where an operator's hand would leave it, the world stepped with
//! the arm on its brake.

mod common;

use common::{run, scene};
use mujoco_rs::prelude::*;
use sim::{Scene, World};
use station_msgs::{SimTaskOutcome, TaskFailure, TaskVerdict};

const SLOTS: usize = 4;

/// Each slot's centre on the rack floor, and whether a bottle stands in it.
fn slots(w: &World) -> [([f64; 3], bool); SLOTS] {
    let m = w.model();
    std::array::from_fn(|i| {
        let s = m
            .name_to_id(MjtObjBase::mjOBJ_SITE, &format!("rack_slot_{i}"))
            .unwrap();
        let centre = w.data().site_xpos()[s];
        let o = w.body_pos(&format!("occupant_{i}")).unwrap();
        let taken = (o[0] - centre[0]).hypot(o[1] - centre[1]) < 0.01 && o[2] > centre[2];
        (centre, taken)
    })
}

/// Puts the bottle's centre at `pos`, at rest: upright, or lying along x as at the start.
fn put_bottle(w: &mut World, pos: [f64; 3], upright: bool) {
    let m = w.model();
    let j = m
        .name_to_id(MjtObjBase::mjOBJ_JOINT, "bottle_free")
        .unwrap();
    let (a, d) = (m.jnt_qposadr()[j] as usize, m.jnt_dofadr()[j] as usize);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let quat = if upright {
        [1.0, 0.0, 0.0, 0.0]
    } else {
        [h, 0.0, h, 0.0]
    };
    let data = w.data_mut();
    data.qpos_mut()[a..a + 3].copy_from_slice(&pos);
    data.qpos_mut()[a + 3..a + 7].copy_from_slice(&quat);
    data.qvel_mut()[d..d + 6].fill(0.0);
}

/// The bottle carried up (a hand lifting it off the table), then let go at `pos`.
fn carry_and_let_go(w: &mut World, pos: [f64; 3], upright: bool) -> SimTaskOutcome {
    put_bottle(w, [pos[0], pos[1], 0.3], upright);
    run(w, 0.002);
    put_bottle(w, pos, upright);
    run(w, 1.5)
}

fn failure(o: &SimTaskOutcome) -> TaskFailure {
    TaskFailure::from_code(o.failure).unwrap()
}

/// A seed whose rack has a free slot and a taken one.
fn mixed_rack() -> World {
    for seed in 0..50 {
        let w = scene(Scene::Bottles, seed);
        let s = slots(&w);
        if s.iter().any(|s| s.1) && s.iter().any(|s| !s.1) {
            return w;
        }
    }
    panic!("no seed in 0..50 has both a free and a taken slot");
}

#[test]
fn the_seed_draws_which_slots_are_taken_and_one_is_always_free() {
    let mut taken_count = [0; SLOTS];
    let seeds = 60;
    for seed in 0..seeds {
        let w = scene(Scene::Bottles, seed);
        let s = slots(&w);
        assert!(s.iter().any(|s| !s.1), "seed {seed}: every slot taken");
        for i in 0..SLOTS {
            taken_count[i] += s[i].1 as usize;
        }
        // The same seed, the same rack.
        assert_eq!(
            slots(&scene(Scene::Bottles, seed)).map(|s| s.1),
            s.map(|s| s.1)
        );
    }
    // Each slot taken in about half of the seeds (8 of the 15 sets hold it).
    for (i, n) in taken_count.iter().enumerate() {
        assert!(*n > 15 && *n < 50, "slot {i} taken in {n} of {seeds} seeds");
    }
}

#[test]
fn a_bottle_nobody_touched_is_no_grasp() {
    let mut w = mixed_rack();
    let o = run(&mut w, 0.5);
    assert_eq!(o.verdict, TaskVerdict::NotYet as u32);
    assert_eq!(failure(&o), TaskFailure::NoGrasp, "{o:?}");
    assert_eq!(o.scene.as_str(), "bottles");
}

#[test]
fn a_bottle_stood_upright_in_a_free_slot_is_a_success() {
    let mut w = mixed_rack();
    let (free, _) = slots(&w).into_iter().find(|s| !s.1).unwrap();
    // 2 mm above the slot's floor: half its 16 cm body over the floor's top.
    let o = carry_and_let_go(&mut w, [free[0], free[1], free[2] + 0.082], true);
    assert_eq!(o.verdict, TaskVerdict::Succeeded as u32, "{o:?}");
    assert_eq!(
        (failure(&o), o.in_target, o.in_hand),
        (TaskFailure::None, 1, 0)
    );
}

#[test]
fn a_bottle_lying_on_the_rack_is_a_misalignment() {
    let mut w = mixed_rack();
    let (free, _) = slots(&w).into_iter().find(|s| !s.1).unwrap();
    // Lying across the top of a free slot, on its walls.
    let o = carry_and_let_go(&mut w, [free[0], free[1], free[2] + 0.11], false);
    assert_ne!(o.verdict, TaskVerdict::Succeeded as u32, "{o:?}");
    assert_eq!(failure(&o), TaskFailure::Misalignment, "{o:?}");
    assert_eq!(o.in_target, 0);
}

#[test]
fn a_bottle_dropped_away_from_the_rack_is_an_unstable_grasp() {
    let mut w = mixed_rack();
    let start = w.body_pos("bottle").unwrap();
    put_bottle(&mut w, [start[0], start[1], start[2] + 0.1], false);
    let o = run(&mut w, 1.5);
    assert_eq!(failure(&o), TaskFailure::UnstableGrasp, "{o:?}");
}
