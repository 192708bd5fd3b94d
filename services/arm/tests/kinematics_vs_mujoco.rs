//! Our Panda forward kinematics and geometric Jacobian against MuJoCo's own, on the very model the
//! sim steps (`shared/sim-scene/models/panda.xml`, site `flange` on link 7): random configurations
//! within the joint limits, MuJoCo's `mj_kinematics` + `mj_comPos` + `mj_jacSite`.
//!
//! Frames: the sim's base is the world frame, so MuJoCo's `site_xpos`, `site_xmat`, `jacp` and
//! `jacr` are all in our base frame. Position and Jacobian are compared directly (both refer to
//! the same point, the flange origin). The orientation may differ from Franka's flange convention
//! by a constant rotation; that offset is found once on the first configuration and must then be
//! the same on every other one.

#![allow(clippy::needless_range_loop)]

use arm_control::nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use arm_control::{PandaKinematics, Q_MAX, Q_MIN, Vector7};
use mujoco_rs::prelude::*;
use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;
use sim::model::ARM_JOINT_NAMES;
use sim::{Scene, World, WorldConfig};

const TOLERANCE: f64 = 1e-6;
const CONFIGURATIONS: usize = 500;

/// A fixed random stream (SplitMix64), so a failing configuration replays.
struct Rng(SplitMix64);

impl Rng {
    fn next_f64(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }
}

#[test]
fn fk_and_jacobian_match_mujoco_site_jacobian_on_random_configurations() {
    let mut world = World::new(WorldConfig {
        scene: Scene::Arm,
        seed: 0,
    })
    .expect("arm scene loads");
    let (qadr, dadr, site, nv) = {
        let m = world.model();
        let mut qadr = [0usize; 7];
        let mut dadr = [0usize; 7];
        for i in 0..7 {
            let j = m
                .name_to_id(MjtObjBase::mjOBJ_JOINT, ARM_JOINT_NAMES[i])
                .expect("arm joint");
            qadr[i] = m.jnt_qposadr()[j] as usize;
            dadr[i] = m.jnt_dofadr()[j] as usize;
        }
        let site = m
            .name_to_id(MjtObjBase::mjOBJ_SITE, "flange")
            .expect("site flange");
        (qadr, dadr, site, m.ffi().nv as usize)
    };
    let kinematics = PandaKinematics::default();
    let mut rng = Rng(SplitMix64::seed_from_u64(0x5EED_F1A9));
    let mut offset: Option<Rotation3<f64>> = None;
    let (mut max_pos, mut max_jac, mut max_rot) = (0.0f64, 0.0f64, 0.0f64);

    for n in 0..CONFIGURATIONS {
        let q = Vector7::from_fn(|i, _| rng.uniform(Q_MIN[i], Q_MAX[i]));
        {
            let data = world.data_mut();
            for i in 0..7 {
                data.qpos_mut()[qadr[i]] = q[i];
            }
            data.kinematics();
            data.com_pos();
        }
        let data = world.data();
        let site_pos = data.site_xpos()[site];
        let site_xmat = data.site_xmat()[site];
        let (jacp, jacr) = data.jac_site(true, true, site);
        assert_eq!(jacp.len(), 3 * nv);

        let (pose, jacobian) = kinematics.tcp_pose_and_jacobian(&q);
        // The pose-only path must agree with the combined one.
        let fk_only = kinematics.tcp_in_base(&q);
        assert!((fk_only.translation.vector - pose.translation.vector).norm() < 1e-12);

        for r in 0..3 {
            max_pos = max_pos.max((pose.translation.vector[r] - site_pos[r]).abs());
            for c in 0..7 {
                let mj_lin = jacp[r * nv + dadr[c]];
                let mj_ang = jacr[r * nv + dadr[c]];
                max_jac = max_jac.max((jacobian[(r, c)] - mj_lin).abs());
                max_jac = max_jac.max((jacobian[(r + 3, c)] - mj_ang).abs());
            }
        }

        // site_xmat is row-major.
        let r_site = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&site_xmat));
        let r_fk = pose.rotation.to_rotation_matrix();
        let found = r_fk.inverse() * r_site;
        let fixed = *offset.get_or_insert(found);
        max_rot = max_rot.max((fixed.matrix() - found.matrix()).abs().max());
        assert!(
            max_pos < TOLERANCE && max_jac < TOLERANCE && max_rot < TOLERANCE,
            "configuration {n} q = {q:?}: position error {max_pos:e}, Jacobian error {max_jac:e}, \
             orientation offset drift {max_rot:e}"
        );
    }
    let fixed = offset.unwrap();
    let angle = UnitQuaternion::from_rotation_matrix(&fixed).angle();
    eprintln!(
        "FK vs MuJoCo over {CONFIGURATIONS} random q: max |position error| {max_pos:.3e} m, \
         max |Jacobian error| {max_jac:.3e}, max orientation-offset drift {max_rot:.3e} \
         (site frame = flange frame turned by {angle:.3e} rad)"
    );
}
