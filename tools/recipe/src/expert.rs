//! The scripted expert operator: what a skilled teleoperator does in an episode, planned from what
//! the operator sees at its start (the robot's pose, the objects' poses: the scene of the
//! episode's seed), played through teleop's scripted source as an operator stream (end-effector
//! targets and hand joints), with a person's imprecision: waypoints off by millimetres, phases
//! that take longer or shorter, a pause before starting, a tremor.
//!
//! Bread pick-and-place, the grasp of `services/hand/tests/grasp.rs` (palm down on the loaf's
//! crown, the fingers across its width in a hook over the far side, the thumb out of the way),
//! lifted with the wrist rolled 30 degrees fingers-down (held level the loaf creeps out of the
//! hook), carried over the basket and turned to its length, lowered, levelled, let go a couple
//! of centimetres above the basket's floor, and the hand taken away.

use anyhow::Context;
use arm_control::{PandaKinematics, Vector7};
use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use sim_scene::rng::Rng;
use sim_scene::stage::{GRASP_FLANGE_Z_M, LOAF_ALONG_FINGERS_M, palm_down};
use sim_scene::{Scene, SceneInstance, WorldConfig};
use station_msgs::{HAND_ACTUATED, StagedFailure};
use teleop::script::{PoseJson, ScriptFrame};

/// What the operator sees at the start of a bread episode.
#[derive(Debug, Clone, Copy)]
pub struct BreadScene {
    pub seed: u64,
    /// The end effector (the flange: the station's TCP) at the robot's start pose.
    pub ee_start: Isometry3<f64>,
    pub loaf: [f64; 3],
    pub loaf_yaw: f64,
    /// The basket's centre on the table (its frame is never rotated).
    pub basket: [f64; 3],
}

impl BreadScene {
    /// The scene of `seed`, as the sim builds it.
    pub fn of_seed(seed: u64) -> anyhow::Result<Self> {
        Self::of_staged(seed, StagedFailure::None)
    }

    /// The scene of `seed` with `failure` staged on it, as the sim stages it (`[service.sim]
    /// stage`): what the operator sees at the start of a self-correction episode.
    pub fn of_staged(seed: u64, failure: StagedFailure) -> anyhow::Result<Self> {
        let mut scene = SceneInstance::new(WorldConfig {
            scene: Scene::Bread,
            seed,
        })
        .with_context(|| format!("the bread scene of seed {seed}"))?;
        scene
            .stage(failure)
            .with_context(|| format!("the bread scene of seed {seed}"))?;
        let (ee_start, loaf, quat) = seen_at_start(&scene, "bread_free")?;
        Ok(Self {
            seed,
            ee_start,
            loaf,
            loaf_yaw: yaw_of(quat),
            basket: scene
                .body_pos("basket")
                .context("the bread scene has no basket")?,
        })
    }
}

/// What an operator sees at a scene's start: the end effector at the robot's start pose, and
/// the position and orientation (w x y z) of the object on free joint `joint`.
pub(crate) fn seen_at_start(
    scene: &SceneInstance,
    joint: &str,
) -> anyhow::Result<(Isometry3<f64>, [f64; 3], [f64; 4])> {
    let m = scene.model();
    let j = m
        .name_to_id(MjtObjBase::mjOBJ_JOINT, joint)
        .with_context(|| format!("the scene has no joint {joint}"))?;
    let a = m.jnt_qposadr()[j] as usize;
    let q = scene.data().qpos();
    let arm: [f64; 7] = std::array::from_fn(|i| q[scene.arm_qpos_adr()[i]]);
    Ok((
        PandaKinematics::default().tcp_in_base(&Vector7::from_column_slice(&arm)),
        [q[a], q[a + 1], q[a + 2]],
        [q[a + 3], q[a + 4], q[a + 5], q[a + 6]],
    ))
}

/// The yaw of an orientation (w x y z) about the world's z.
pub(crate) fn yaw_of([w, x, y, z]: [f64; 4]) -> f64 {
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// One key of a plan: where the end effector and the hand are `t_s` after the start.
#[derive(Debug, Clone, Copy)]
pub struct Key {
    pub t_s: f64,
    pub ee: Isometry3<f64>,
    pub hand: [f64; HAND_ACTUATED],
}

/// An operator's motion: keys joined by smooth (smoothstep) blends.
#[derive(Debug, Clone)]
pub struct Plan {
    pub keys: Vec<Key>,
}

impl Plan {
    pub fn duration_s(&self) -> f64 {
        self.keys.last().map_or(0.0, |k| k.t_s)
    }

    /// The end effector and the hand at `t_s`.
    pub fn at(&self, t_s: f64) -> (Isometry3<f64>, [f64; HAND_ACTUATED]) {
        let keys = &self.keys;
        let i = keys.partition_point(|k| k.t_s <= t_s);
        if i == 0 {
            return (keys[0].ee, keys[0].hand);
        }
        if i == keys.len() {
            let k = keys[keys.len() - 1];
            return (k.ee, k.hand);
        }
        let (a, b) = (&keys[i - 1], &keys[i]);
        let s = smooth((t_s - a.t_s) / (b.t_s - a.t_s));
        let ee = Isometry3::from_parts(
            a.ee.translation
                .vector
                .lerp(&b.ee.translation.vector, s)
                .into(),
            a.ee.rotation.slerp(&b.ee.rotation, s),
        );
        let hand = std::array::from_fn(|j| a.hand[j] + (b.hand[j] - a.hand[j]) * s);
        (ee, hand)
    }

    /// The plan as an operator stream at `rate_hz`, with a tremor (a person's hand is never
    /// still: sub-millimetre, 3-8 Hz) drawn from `rng`.
    pub fn script(&self, rate_hz: f64, rng: &mut Rng) -> Vec<ScriptFrame> {
        let tremor: [(f64, f64, f64); 3] = std::array::from_fn(|_| {
            (
                TREMOR_M * (0.5 + rng.unit()),
                2.0 * std::f64::consts::PI * (3.0 + 5.0 * rng.unit()),
                2.0 * std::f64::consts::PI * rng.unit(),
            )
        });
        let n = (self.duration_s() * rate_hz).ceil() as usize + 1;
        (0..n)
            .map(|k| {
                let t = k as f64 / rate_hz;
                let (mut ee, hand) = self.at(t);
                for (axis, (amp, w, phase)) in tremor.iter().enumerate() {
                    ee.translation.vector[axis] += amp * (w * t + phase).sin();
                }
                ScriptFrame {
                    t_s: t,
                    clutch: true,
                    ee_target_in_base: Some(PoseJson::from(&ee)),
                    hand_rad: Some(hand.to_vec()),
                    ..Default::default()
                }
            })
            .collect()
    }
}

fn smooth(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// The tremor's amplitude (m).
const TREMOR_M: f64 = 0.0003;
// Where the loaf's centre sits along the fingers from the flange, and the flange's height while
// grasping (the palm presses a few mm into the 8 cm crown), the hand test's grasp, come from
// `sim_scene::stage`: the staged failures hover the hand in the same grasp.
/// Above the loaf before descending; the lift; the carry (the loaf's underside well over the
/// basket's 8.5 cm walls).
const PRE_GRASP_M: f64 = 0.12;
const LIFT_M: f64 = 0.15;
const CARRY_LIFT_M: f64 = 0.16;
/// The loaf's centre above the basket's floor top when it is let go: its underside a few mm up (it hangs in the hook higher than the grasp put it).
const RELEASE_CENTRE_ABOVE_FLOOR_M: f64 = 0.045;
const BASKET_FLOOR_TOP_M: f64 = 0.01;
/// Rolled 30 degrees, the loaf's lowest edge is this much further below its centre than level.
const ROLLED_EXTRA_HEIGHT_M: f64 = 0.025;

/// The hook: fingers at MCP 1.6, PIP 0.6, abduction 0; the thumb out along the palm.
pub fn hook(curl: f64) -> [f64; HAND_ACTUATED] {
    let mut q = [0.0; HAND_ACTUATED];
    q[1] = -0.2 * curl;
    for f in 0..4 {
        q[4 + 3 * f + 1] = 1.6 * curl;
        q[4 + 3 * f + 2] = 0.6 * curl;
    }
    q
}

/// Letting go: the fingers bent back to their limit (MCP -0.2), the thumb open.
pub fn released() -> [f64; HAND_ACTUATED] {
    let mut q = [0.0; HAND_ACTUATED];
    for f in 0..4 {
        q[4 + 3 * f + 1] = -0.2;
    }
    q
}

/// How the expert carries the loaf: the wrist's roll and the held phases' nominal durations (s).
#[derive(Debug, Clone, Copy)]
pub struct Carry {
    pub roll_deg: f64,
    pub lift_s: f64,
    pub carry_s: f64,
    pub lower_s: f64,
    pub level_s: f64,
    pub release_s: f64,
    /// Where the loaf is aimed, off the basket's centre away from the palm (m): carried, the loaf
    /// slides a few centimetres towards the heel of the hand from where the grasp put it.
    pub aim_away_m: f64,
}

impl Default for Carry {
    fn default() -> Self {
        Self {
            roll_deg: -30.0,
            // Quick: the loaf creeps out of the hook in about 7 s.
            lift_s: 2.0,
            carry_s: 3.0,
            lower_s: 1.5,
            level_s: 0.8,
            release_s: 1.0,
            // Dry runs of seeds 1000-1015: 2-3.5 cm left the loaf on the near wall, 4.5 one in
            // 16, 5 and 6 none.
            aim_away_m: 0.055,
        }
    }
}

/// The expert's bread episode for `scene`, its imprecision drawn from `rng`.
pub fn bread(scene: &BreadScene, rng: &mut Rng) -> Plan {
    bread_with(scene, rng, Carry::default())
}

/// [`bread`] with another way of carrying.
pub fn bread_with(scene: &BreadScene, rng: &mut Rng, c: Carry) -> Plan {
    let roll_rad = c.roll_deg.to_radians();
    let yaw = scene.loaf_yaw;
    // The grasp frame: the palm faces down (flange y = -z), the fingers (flange z) across the
    // loaf's width.
    let zf = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    let grasp_rot = palm_down(yaw);
    // A person places the hand to a few millimetres.
    let off = |rng: &mut Rng, half_xy: f64, half_z: f64| {
        Vector3::new(
            rng.symmetric(half_xy),
            rng.symmetric(half_xy),
            rng.symmetric(half_z),
        )
    };
    let loaf = Vector3::from(scene.loaf);
    let grasp_at = Vector3::new(loaf.x, loaf.y, 0.0) - LOAF_ALONG_FINGERS_M * zf
        + Vector3::new(0.0, 0.0, GRASP_FLANGE_Z_M)
        + off(rng, 0.003, 0.002);
    let grasp = Isometry3::from_parts(Translation3::from(grasp_at), grasp_rot);
    let pre = Isometry3::from_parts(
        Translation3::from(grasp_at + Vector3::new(0.0, 0.0, PRE_GRASP_M) + off(rng, 0.01, 0.01)),
        grasp_rot,
    );
    // The loaf held in the hand: its pose in the flange's frame at the grasp.
    let loaf_pose = |p: Vector3<f64>, yaw: f64, roll: f64| {
        let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll);
        Isometry3::from_parts(Translation3::from(p), r)
    };
    let loaf_in_flange = grasp.inverse() * loaf_pose(loaf, yaw, 0.0);
    let flange_for = |loaf_at: Isometry3<f64>| loaf_at * loaf_in_flange.inverse();
    // Lift: straight up, the wrist rolled about the loaf's length.
    let lift = {
        let roll = UnitQuaternion::from_axis_angle(
            &Unit::new_normalize(Vector3::new(yaw.cos(), yaw.sin(), 0.0)),
            roll_rad,
        );
        let mut p = grasp;
        p.translation.vector.z += LIFT_M;
        p.rotation = roll * p.rotation;
        p
    };
    // Over the basket the loaf is turned to the basket's length (yaw 0 or pi, whichever is
    // nearer), carried high, lowered, levelled, let go.
    let basket = Vector3::from(scene.basket);
    let place_yaw = if yaw.abs() <= std::f64::consts::FRAC_PI_2 {
        0.0
    } else {
        yaw.signum() * std::f64::consts::PI
    };
    let toward_palm = -Vector3::new(-place_yaw.sin(), place_yaw.cos(), 0.0);
    let over = |dz: f64, roll: f64, noise: Vector3<f64>| {
        let p = Vector3::new(
            basket.x,
            basket.y,
            basket.z + BASKET_FLOOR_TOP_M + RELEASE_CENTRE_ABOVE_FLOOR_M + dz,
        ) - c.aim_away_m * toward_palm
            + noise;
        flange_for(loaf_pose(p, place_yaw, roll))
    };
    let carry = over(CARRY_LIFT_M, roll_rad, off(rng, 0.01, 0.01));
    let place_noise = off(rng, 0.008, 0.004);
    // Lowered still rolled (the hook carries it; levelled in the air it slid out), its lowest
    // edge just above the floor; levelled on the way down to the floor; let go.
    let lower = over(ROLLED_EXTRA_HEIGHT_M, roll_rad, place_noise);
    let level = over(0.0, 0.0, place_noise);
    // Away: up, slowly for the first few centimetres.
    let mut clear = level;
    clear.translation.vector.z += 0.03;
    let mut retreat = level;
    retreat.translation.vector.z += 0.12;

    // Phase durations (s), each a person's: 0.85x to 1.25x the nominal.
    let dur = |rng: &mut Rng, nominal: f64| nominal * (0.85 + 0.4 * rng.unit());
    let (open, closed) = (hook(0.0), hook(1.0));
    let mut keys = Vec::new();
    let mut t = 0.0;
    let mut key = |t: f64, ee: Isometry3<f64>, hand| keys.push(Key { t_s: t, ee, hand });
    key(t, scene.ee_start, open);
    t += 0.3 + 0.7 * rng.unit(); // the operator's reaction before moving
    key(t, scene.ee_start, open);
    t += dur(rng, 3.5);
    key(t, pre, open);
    t += dur(rng, 2.0);
    key(t, grasp, open);
    t += dur(rng, 0.5);
    key(t, grasp, open);
    t += dur(rng, 1.5);
    key(t, grasp, closed);
    t += dur(rng, 0.5);
    key(t, grasp, closed);
    t += dur(rng, c.lift_s);
    key(t, lift, closed);
    t += dur(rng, c.carry_s);
    key(t, carry, closed);
    t += dur(rng, c.lower_s);
    key(t, lower, closed);
    t += dur(rng, c.level_s);
    key(t, level, closed);
    // Let go: the fingers open past straight.
    let release = released();
    t += dur(rng, c.release_s);
    key(t, level, release);
    t += dur(rng, 1.5);
    key(t, clear, release);
    t += dur(rng, 1.5);
    key(t, retreat, release);
    // Still, while the loaf settles and the collector looks.
    t += 1.5;
    key(t, retreat, release);
    Plan { keys }
}
