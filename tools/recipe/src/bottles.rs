//! The scripted expert for bottle sorting (paper: grasp a bottle lying on the conveyor, insert
//! it upright into a free slot of the rack): the bottle's neck pinched from above between the
//! index and ring fingertips at its axis' height (the battery expert's pinch), lifted slowly so
//! that the bottle swings down from the pinch and hangs upright, carried high over the free slot
//! nearest it (the pinch line across the rack, its neighbours stand along it), lowered into the
//! slot, let go a few millimetres above its floor, and the hand taken up.
//!
//! A hook grasp across the lying bottle (the bread expert's) rolled it away under the palm.

use crate::battery::{fingers_down, flange_x_yaw, nearest_yaw, pinch_hand};
use crate::expert::{Key, Plan, seen_at_start};
use anyhow::Context;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sim_scene::rng::Rng;
use sim_scene::{Scene, SceneInstance, WorldConfig};
use station_msgs::HAND_ACTUATED;
use std::f64::consts::FRAC_PI_2;

/// What the operator sees at the start of a bottle episode.
#[derive(Debug, Clone, Copy)]
pub struct BottlesScene {
    pub seed: u64,
    pub ee_start: Isometry3<f64>,
    /// The bottle's pose (its body's z axis runs from the bottom to the neck).
    pub bottle: Isometry3<f64>,
    /// The centre of the free slot it goes into, on the rack's floor.
    pub slot: [f64; 3],
}

impl BottlesScene {
    /// The scene of `seed`, as the sim builds it; the free slot nearest the bottle.
    pub fn of_seed(seed: u64) -> anyhow::Result<Self> {
        let scene = SceneInstance::new(WorldConfig {
            scene: Scene::Bottles,
            seed,
        })
        .with_context(|| format!("the bottles scene of seed {seed}"))?;
        let (ee_start, p, [w, x, y, z]) = seen_at_start(&scene, "bottle_free")?;
        let bottle = Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
        );
        let mut free = Vec::new();
        for i in 0..4 {
            let c = scene
                .site_pos(&format!("rack_slot_{i}"))
                .context("the rack's slot sites")?;
            let o = scene
                .body_pos(&format!("occupant_{i}"))
                .context("the rack's occupants")?;
            // An occupant parked under the table leaves its slot free.
            if o[2] < c[2] {
                free.push(c);
            }
        }
        let b = bottle.translation.vector;
        let slot = free
            .into_iter()
            .min_by(|p, q| {
                let d = |s: &[f64; 3]| (s[0] - b.x).hypot(s[1] - b.y);
                d(p).total_cmp(&d(q))
            })
            .context("the rack has no free slot")?;
        Ok(Self {
            seed,
            ee_start,
            bottle,
            slot,
        })
    }
}

/// The bottle (`models/scene_bottles.xml`): where the pinch goes on its neck (from the body's
/// centre along its axis: the neck runs from 0.08 to 0.132), and how far that is above its bottom.
const PINCH_ALONG_AXIS_M: f64 = 0.106;
const BOTTOM_BELOW_CENTRE_M: f64 = 0.08;
/// Let go this high above the slot's floor.
const RELEASE_ABOVE_FLOOR_M: f64 = 0.005;
/// Carried with its bottom this far above the slot's floor: over the rack's walls and the
/// bottles standing in it (their necks end 21.7 cm up).
const CARRY_ABOVE_FLOOR_M: f64 = 0.26;

/// The expert's bottle episode for `scene`, its imprecision drawn from `rng`.
pub fn bottles(scene: &BottlesScene, rng: &mut Rng) -> Plan {
    let off = |rng: &mut Rng, half_xy: f64, half_z: f64| {
        Vector3::new(
            rng.symmetric(half_xy),
            rng.symmetric(half_xy),
            rng.symmetric(half_z),
        )
    };
    let axis = scene.bottle.rotation * Vector3::z();
    let neck = scene.bottle.translation.vector + PINCH_ALONG_AXIS_M * axis;
    // The pinch line across the neck, turned as little as may be from the start.
    let across = axis.y.atan2(axis.x) + FRAC_PI_2;
    let pick_yaw =
        nearest_yaw(across, flange_x_yaw(&scene.ee_start)) + rng.symmetric(3f64.to_radians());
    let pinch_at = neck + off(rng, 0.002, 0.001);
    let grasp = fingers_down(pick_yaw, pinch_at);
    let pre = fingers_down(
        pick_yaw,
        pinch_at + Vector3::new(0.0, 0.0, 0.08) + off(rng, 0.005, 0.005),
    );
    // Lifted until the bottle hangs clear of the table from the pinch.
    let hanging = fingers_down(
        pick_yaw,
        pinch_at + Vector3::new(0.0, 0.0, PINCH_ALONG_AXIS_M + BOTTOM_BELOW_CENTRE_M + 0.06),
    );
    let slot = Vector3::from(scene.slot);
    // Over the slot the pinch line runs across the rack (the world's y).
    let place_yaw = nearest_yaw(FRAC_PI_2, pick_yaw) + rng.symmetric(2f64.to_radians());
    let above_slot = |above_floor: f64, noise: Vector3<f64>| {
        let mut p = slot + noise;
        p.z = slot.z + above_floor + BOTTOM_BELOW_CENTRE_M + PINCH_ALONG_AXIS_M + noise.z;
        fingers_down(place_yaw, p)
    };
    let carry = above_slot(CARRY_ABOVE_FLOOR_M, off(rng, 0.01, 0.01));
    let place_noise = off(rng, 0.003, 0.002);
    // Its bottom 3.5 cm over the walls' top (7.5 cm) before it goes in, slowly.
    let over = above_slot(0.11, place_noise);
    let place = above_slot(RELEASE_ABOVE_FLOOR_M, place_noise);
    let away = above_slot(0.2, place_noise);

    let dur = |rng: &mut Rng, nominal: f64| nominal * (0.85 + 0.4 * rng.unit());
    let (wide, pinched) = (pinch_hand(0.2), pinch_hand(-0.3));
    let rest = [0.0; HAND_ACTUATED];
    let mut keys = Vec::new();
    let mut t = 0.0;
    let mut key = |t: f64, ee: Isometry3<f64>, hand| keys.push(Key { t_s: t, ee, hand });
    key(t, scene.ee_start, rest);
    t += 0.3 + 0.7 * rng.unit();
    key(t, scene.ee_start, rest);
    t += dur(rng, 3.5);
    key(t, pre, wide);
    t += dur(rng, 1.5);
    key(t, grasp, wide);
    t += dur(rng, 0.4);
    key(t, grasp, wide);
    t += dur(rng, 1.0);
    key(t, grasp, pinched);
    t += dur(rng, 0.4);
    key(t, grasp, pinched);
    // Slowly: the bottle swings down from the pinch as its bottom leaves the table.
    t += dur(rng, 3.0);
    key(t, hanging, pinched);
    t += dur(rng, 1.5);
    key(t, hanging, pinched);
    t += dur(rng, 3.5);
    key(t, carry, pinched);
    t += dur(rng, 1.0);
    key(t, carry, pinched);
    t += dur(rng, 2.0);
    key(t, over, pinched);
    t += dur(rng, 0.5);
    key(t, over, pinched);
    t += dur(rng, 2.5);
    key(t, place, pinched);
    t += dur(rng, 0.4);
    key(t, place, pinched);
    t += dur(rng, 0.6);
    key(t, place, wide);
    t += dur(rng, 1.5);
    key(t, away, wide);
    t += 1.5;
    key(t, away, wide);
    Plan { keys }
}
