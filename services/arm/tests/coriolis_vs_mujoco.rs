//! Our Coriolis model (`arm_control::PandaDynamics`, Newton-Euler on Gaz et al.'s parameters)
//! against MuJoCo's own bias force on the very models the sim steps: `qfrc_bias` at (q, dq) minus
//! `qfrc_bias` at (q, 0), which leaves MuJoCo's `C(q, dq) dq` without gravity. Random joint
//! positions within the limits and speeds within the Panda's velocity limits; the arm alone
//! (no payload) and the arm with the hand (fingers straight and still, the station file's default
//! payload). And the default payload itself against MuJoCo's composite of the hand model.

#![allow(clippy::needless_range_loop)]

use arm_control::nalgebra::{Matrix3, Vector3};
use arm_control::{DQ_MAX, PandaDynamics, Payload, Q_MAX, Q_MIN, Vector7};
use mujoco_rs::prelude::*;
use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;
use sim::model::{ARM_JOINT_NAMES, HAND_JOINT_NAMES};
use sim::{Scene, World, WorldConfig};
use station_config::HAND_PAYLOAD;

const STATES: usize = 500;

struct Rng(SplitMix64);

impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// `qpos` / `qvel` addresses of the named joints.
fn addresses(world: &World, names: &[&str]) -> Vec<(usize, usize)> {
    let m = world.model();
    names
        .iter()
        .map(|name| {
            let j = m
                .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
                .unwrap_or_else(|| panic!("joint {name}"));
            (m.jnt_qposadr()[j] as usize, m.jnt_dofadr()[j] as usize)
        })
        .collect()
}

/// The largest |ours - MuJoCo's| over random states, Nm, and the largest MuJoCo Coriolis torque
/// seen (for scale).
fn worst_error(scene: Scene, payload: &Payload, seed: u64) -> (f64, f64) {
    let mut world = World::new(WorldConfig { scene, seed: 0 }).expect("scene loads");
    let arm = addresses(&world, &ARM_JOINT_NAMES);
    let hand = if scene == Scene::Arm {
        Vec::new()
    } else {
        addresses(&world, &HAND_JOINT_NAMES)
    };
    let dynamics = PandaDynamics::with_payload(payload);
    let mut rng = Rng(SplitMix64::seed_from_u64(seed));
    let (mut worst, mut largest) = (0.0f64, 0.0f64);
    for n in 0..STATES {
        let q = Vector7::from_fn(|i, _| rng.uniform(Q_MIN[i], Q_MAX[i]));
        let dq = Vector7::from_fn(|i, _| rng.uniform(-DQ_MAX[i], DQ_MAX[i]));
        let mut bias = |moving: bool| {
            let data = world.data_mut();
            data.qvel_mut().fill(0.0);
            for (i, &(qadr, dadr)) in arm.iter().enumerate() {
                data.qpos_mut()[qadr] = q[i];
                data.qvel_mut()[dadr] = if moving { dq[i] } else { 0.0 };
            }
            // The fingers straight, as the payload assumes.
            for &(qadr, _) in &hand {
                data.qpos_mut()[qadr] = 0.0;
            }
            data.forward();
            Vector7::from_fn(|i, _| data.qfrc_bias()[arm[i].1])
        };
        let mujoco = bias(true) - bias(false);
        let ours = dynamics.coriolis(&q, &dq);
        let error = (ours - mujoco).amax();
        assert!(
            error < 0.01,
            "{scene:?} state {n}: q {q:?} dq {dq:?}: ours {ours:?} MuJoCo {mujoco:?}"
        );
        worst = worst.max(error);
        largest = largest.max(mujoco.amax());
    }
    (worst, largest)
}

#[test]
fn coriolis_matches_mujocos_bias_force_on_the_arm_alone() {
    let (worst, largest) = worst_error(Scene::Arm, &Payload::NONE, 0xC0_F1);
    eprintln!(
        "arm alone, {STATES} random states: max |ours - MuJoCo| {worst:.3e} Nm \
         (largest Coriolis torque {largest:.2} Nm)"
    );
    // The same parameters on both sides: only rounding is left.
    assert!(worst < 1e-9, "{worst:e} Nm");
}

#[test]
fn coriolis_matches_mujocos_bias_force_with_the_hand_as_payload() {
    let (worst, largest) = worst_error(Scene::Table, &HAND_PAYLOAD, 0xC0_F2);
    eprintln!(
        "arm + hand (payload {} kg), {STATES} random states: max |ours - MuJoCo| {worst:.3e} Nm \
         (largest Coriolis torque {largest:.2} Nm)",
        HAND_PAYLOAD.mass_kg
    );
    // The payload's rounded figures are all that differ.
    assert!(worst < 1e-4, "{worst:e} Nm");
}

/// The hand's mass, centre of mass and inertia in the flange frame, from MuJoCo's bodies below
/// the flange (fingers straight).
fn hand_composite_in_flange(world: &mut World) -> Payload {
    for &(qadr, _) in &addresses(world, &HAND_JOINT_NAMES) {
        world.data_mut().qpos_mut()[qadr] = 0.0;
    }
    world.data_mut().forward();
    let m = world.model();
    let data = world.data();
    let mount = m
        .name_to_id(MjtObjBase::mjOBJ_BODY, "hand_mount")
        .expect("body hand_mount");
    let flange_pos = Vector3::from(data.xpos()[mount]);
    let flange_rot = Matrix3::from_row_slice(&data.xmat()[mount]);
    let below_mount = |mut b: usize| {
        while b != 0 {
            if b == mount {
                return true;
            }
            b = m.body_parentid()[b] as usize;
        }
        false
    };
    let bodies: Vec<(f64, Vector3<f64>, Matrix3<f64>)> = (0..m.ffi().nbody as usize)
        .filter(|&b| below_mount(b) && m.body_mass()[b] > 0.0)
        .map(|b| {
            let com = flange_rot.transpose() * (Vector3::from(data.xipos()[b]) - flange_pos);
            let axes = flange_rot.transpose() * Matrix3::from_row_slice(&data.ximat()[b]);
            let diagonal = Matrix3::from_diagonal(&Vector3::from(m.body_inertia()[b]));
            (m.body_mass()[b], com, axes * diagonal * axes.transpose())
        })
        .collect();
    let mass: f64 = bodies.iter().map(|b| b.0).sum();
    let com = bodies.iter().map(|b| b.1 * b.0).sum::<Vector3<f64>>() / mass;
    let inertia = bodies
        .iter()
        .map(|(mb, c, i)| {
            let r = c - com;
            i + (Matrix3::identity() * r.norm_squared() - r * r.transpose()) * *mb
        })
        .sum::<Matrix3<f64>>();
    Payload {
        mass_kg: mass,
        com_in_flange_m: com.into(),
        inertia_kg_m2: [
            inertia[(0, 0)],
            inertia[(1, 1)],
            inertia[(2, 2)],
            inertia[(0, 1)],
            inertia[(0, 2)],
            inertia[(1, 2)],
        ],
    }
}

#[test]
fn the_default_payload_is_the_sim_hand() {
    let mut world = World::new(WorldConfig {
        scene: Scene::Table,
        seed: 0,
    })
    .expect("table scene loads");
    let hand = hand_composite_in_flange(&mut world);
    eprintln!("the sim hand as a payload: {hand:?}");
    assert!(
        (hand.mass_kg - HAND_PAYLOAD.mass_kg).abs() < 1e-9,
        "{hand:?}"
    );
    for k in 0..3 {
        assert!(
            (hand.com_in_flange_m[k] - HAND_PAYLOAD.com_in_flange_m[k]).abs() < 1e-6,
            "{hand:?}"
        );
    }
    for k in 0..6 {
        assert!(
            (hand.inertia_kg_m2[k] - HAND_PAYLOAD.inertia_kg_m2[k]).abs() < 1e-7,
            "{hand:?}"
        );
    }
}
