//! A scripted grasp in scene bread: the arm (arm-control's impedance pipeline, clocked by sim
//! time) goes above the loaf, descends, the hand controller closes the hand, the arm lifts 10 cm
//! and holds 4 s.
//!
//! The grasp: palm down on the loaf's crown (palm face = world -z), the fingers across the loaf's
//! width (flange z along the loaf's +y), the loaf's near side against the heel of the hand (the
//! wrist link), the four fingers in a hook (MCP 1.6, PIP 0.6) over the far side. The thumb is
//! kept extended out of the way: flexed, it pressed on the crown and pushed the loaf out of the
//! hook during the lift (it rose 7.7 cm, then fell).
//!
//! A tighter curl does not hold: with PIP 1.7 the fingers press on the far side above its middle
//! and wedge the loaf against the rounded end of link 7 (15 to 65 N there, pointing down and out
//! of the hand), so it slid out about 1.5 s after the lift; a hold of 1 s hid that. With PIP 0.6
//! it creeps down about 1.5 mm/s (seeds 0, 3, 7).

mod common;

use arm_control::nalgebra::{Isometry3, Translation3, Vector3};
use common::{Rig, blend, rotation_from_axes};
use sim::Scene;

/// The loaf's yaw, from its free joint's quaternion (the last 7 qpos: position, w x y z).
fn loaf_yaw(rig: &Rig) -> f64 {
    let q = rig.world.data().qpos();
    let n = q.len();
    let (w, x, y, z) = (q[n - 4], q[n - 3], q[n - 2], q[n - 1]);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

const OPEN: [f64; 16] = [0.0; 16];

/// Fingers at (`mcp`, `pip`), abduction 0, the thumb at `thumb`.
fn hand_pose(mcp: f64, pip: f64, thumb: [f64; 4]) -> [f64; 16] {
    let mut q = [0.0; 16];
    q[..4].copy_from_slice(&thumb);
    for f in 0..4 {
        q[4 + 3 * f + 1] = mcp;
        q[4 + 3 * f + 2] = pip;
    }
    q
}

/// Where the loaf's centre sits along the fingers' direction from the flange (m).
const LOAF_ALONG_FLANGE_Z: f64 = 0.045;
/// Flange height while grasping: the palm face (1.5 cm below the flange axis) presses ~5 mm into
/// the crown (top at 8 cm).
const GRASP_FLANGE_Z: f64 = 0.09;
const LIFT: f64 = 0.10;

struct Outcome {
    start_z: f64,
    lifted_z: f64,
    min_z_during_hold: f64,
    max_palm_distance: f64,
}

fn grasp_and_lift(seed: u64) -> Outcome {
    let mut rig = Rig::new(Scene::Bread, seed);
    let loaf0 = rig
        .world
        .body_pos("bread")
        .expect("the loaf is body `bread`");
    let yaw = loaf_yaw(&rig);
    let loaf_y = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    let zf = loaf_y;
    let yf = Vector3::new(0.0, 0.0, -1.0);
    let rot = rotation_from_axes(yf.cross(&zf), yf, zf);
    let centre = Vector3::new(loaf0[0], loaf0[1], 0.0) - LOAF_ALONG_FLANGE_Z * zf;
    let at =
        |z: f64| Isometry3::from_parts(Translation3::from(centre + Vector3::new(0.0, 0.0, z)), rot);
    let (start, pre, grasp, lift) = (
        rig.flange(),
        at(GRASP_FLANGE_Z + 0.12),
        at(GRASP_FLANGE_Z),
        at(GRASP_FLANGE_Z + LIFT),
    );
    let closed = hand_pose(1.6, 0.6, [0.0, -0.2, 0.0, 0.0]);
    // Each phase: ms of sim time, arm from -> to, hand from -> to (both blended).
    let run = |rig: &mut Rig,
               ms: u64,
               from: Isometry3<f64>,
               to: Isometry3<f64>,
               h0: [f64; 16],
               h1: [f64; 16]| {
        let (mut min_z, mut max_d) = (f64::INFINITY, 0.0f64);
        for k in 0..ms {
            let s = k as f64 / ms as f64;
            let mut h = [0.0; 16];
            for i in 0..16 {
                h[i] = h0[i] + (h1[i] - h0[i]) * s;
            }
            rig.step(Some(h), Some(blend(&from, &to, s)));
            let b = rig.world.body_pos("bread").unwrap();
            let p = rig.world.site_pos("palm_center").unwrap();
            min_z = min_z.min(b[2]);
            max_d = max_d.max(
                ((b[0] - p[0]).powi(2) + (b[1] - p[1]).powi(2) + (b[2] - p[2]).powi(2)).sqrt(),
            );
        }
        (min_z, max_d)
    };
    run(&mut rig, 3000, start, pre, OPEN, OPEN);
    run(&mut rig, 1500, pre, grasp, OPEN, OPEN);
    run(&mut rig, 1000, grasp, grasp, OPEN, closed);
    run(&mut rig, 500, grasp, grasp, closed, closed);
    run(&mut rig, 2000, grasp, lift, closed, closed);
    let lifted_z = rig.world.body_pos("bread").unwrap()[2];
    let (min_z_during_hold, max_palm_distance) = run(&mut rig, 4000, lift, lift, closed, closed);
    assert_eq!(rig.law.counters().rejected_non_finite, 0);
    Outcome {
        start_z: loaf0[2],
        lifted_z,
        min_z_during_hold,
        max_palm_distance,
    }
}

#[test]
fn a_scripted_grasp_lifts_the_bread_loaf() {
    for seed in [0, 7] {
        let o = grasp_and_lift(seed);
        eprintln!(
            "seed {seed}: loaf z {:.4} -> {:.4} after the lift, lowest {:.4} during the 4 s hold; loaf to palm at most {:.3} m",
            o.start_z, o.lifted_z, o.min_z_during_hold, o.max_palm_distance
        );
        assert!(
            o.lifted_z - o.start_z > 0.05,
            "seed {seed}: the loaf rose only {:.4} m",
            o.lifted_z - o.start_z
        );
        assert!(
            o.min_z_during_hold - o.start_z > 0.05,
            "seed {seed}: the loaf fell to {:.4} m above its start during the hold",
            o.min_z_during_hold - o.start_z
        );
        assert!(
            o.max_palm_distance < 0.1,
            "seed {seed}: the loaf moved {:.3} m from the palm",
            o.max_palm_distance
        );
    }
}
