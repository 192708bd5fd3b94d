//! The scripted expert for battery insertion (paper: pick the cell, carry it, insert it into the
//! slot and punch it home): the cell pinched end to end between the index and ring fingertips,
//! the fingers pointing down (the middle and little fingers curled out of the way), lifted,
//! turned to the slot's length over the holder, let go just above the slot so that it drops
//! onto the slot's latches, and then pushed past them with both fingertips (the final push).

use crate::expert::{Key, Plan, seen_at_start, yaw_of};
use anyhow::Context;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sim_scene::rng::Rng;
use sim_scene::{Scene, SceneInstance, WorldConfig};
use station_msgs::HAND_ACTUATED;
use std::f64::consts::{FRAC_PI_2, PI};

/// What the operator sees at the start of a battery episode.
#[derive(Debug, Clone, Copy)]
pub struct BatteryScene {
    pub seed: u64,
    /// The end effector (the flange) at the robot's start pose.
    pub ee_start: Isometry3<f64>,
    /// The cell's centre and the yaw of its axis.
    pub cell: [f64; 3],
    pub cell_yaw: f64,
    /// The holder's origin on the table (never rotated: its slot runs along the world's y).
    pub holder: [f64; 3],
}

impl BatteryScene {
    /// The scene of `seed`, as the sim builds it.
    pub fn of_seed(seed: u64) -> anyhow::Result<Self> {
        let scene = SceneInstance::new(WorldConfig {
            scene: Scene::Battery,
            seed,
        })
        .with_context(|| format!("the battery scene of seed {seed}"))?;
        let (ee_start, cell, quat) = seen_at_start(&scene, "battery_free")?;
        Ok(Self {
            seed,
            ee_start,
            cell,
            // The cell's capsule lies along its body's x.
            cell_yaw: yaw_of(quat),
            holder: scene
                .body_pos("holder")
                .context("the battery scene has no holder")?,
        })
    }
}

/// The index and ring fingertips in the flange's frame (the hand model's `index_tip` and
/// `ring_tip` sites: the ring finger is 3 mm longer).
const INDEX_TIP: [f64; 3] = [0.033, 0.001, 0.184];
const RING_TIP: [f64; 3] = [-0.011, 0.001, 0.187];
/// The middle fingertip: it pushes the cell home at its middle, so both of its ends pass the
/// latches together (two pads pushing its ends tipped it, one end in, one on the latches).
const MIDDLE_TIP: [f64; 3] = [0.011, 0.001, 0.1956];
/// The fingertip pads' radius.
const PAD_RADIUS_M: f64 = 0.0095;
/// The holder: its slot's side walls' top, the height of a cell resting on the latches, of a
/// seated one (`models/scene_battery.xml`).
const WALL_TOP_M: f64 = 0.036;
const ON_LATCHES_M: f64 = 0.0286;

/// The hand: index and ring spread by `spread` (rad of abduction each, outwards), the middle
/// and little fingers curled into the palm, the thumb along it.
pub(crate) fn pinch_hand(spread: f64) -> [f64; HAND_ACTUATED] {
    let mut q = [0.0; HAND_ACTUATED];
    let (index, middle, ring, little) = (4, 7, 10, 13);
    q[index] = spread;
    q[ring] = -spread;
    for f in [middle, little] {
        q[f + 1] = 1.5;
        q[f + 2] = 1.2;
    }
    q
}

/// The hand pointing its middle finger, the others curled into the palm.
fn press_hand() -> [f64; HAND_ACTUATED] {
    let mut q = [0.0; HAND_ACTUATED];
    for f in [4, 10, 13] {
        q[f + 1] = 1.5;
        q[f + 2] = 1.2;
    }
    q
}

/// The flange with the fingers pointing down, tilted about the palm's normal so that the index
/// and ring fingertips are level, the line through them at `yaw` and the point between them at
/// `at`.
pub(crate) fn fingers_down(yaw: f64, at: Vector3<f64>) -> Isometry3<f64> {
    let (i, r) = (Vector3::from(INDEX_TIP), Vector3::from(RING_TIP));
    fingers_down_at(yaw, at, (i + r) / 2.0)
}

/// [`fingers_down`] with the flange's point `point` (its frame) at `at`.
fn fingers_down_at(yaw: f64, at: Vector3<f64>, point: Vector3<f64>) -> Isometry3<f64> {
    let x = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let z = Vector3::new(0.0, 0.0, -1.0);
    let down = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, z.cross(&x), z]),
    ));
    let (i, r) = (Vector3::from(INDEX_TIP), Vector3::from(RING_TIP));
    // Turning about the flange's y by `tilt` lowers the index tip against the ring's.
    let tilt = -((r.z - i.z) / (i.x - r.x)).atan();
    let rot = down * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt);
    Isometry3::from_parts(Translation3::from(at - rot * point), rot)
}

/// The yaw of `axis_yaw` or its opposite (a cell's axis has no direction) nearest to `from`.
pub(crate) fn nearest_yaw(axis_yaw: f64, from: f64) -> f64 {
    let wrap = |a: f64| (a + PI).rem_euclid(2.0 * PI) - PI;
    let a = wrap(axis_yaw);
    let b = wrap(axis_yaw + PI);
    if wrap(a - from).abs() <= wrap(b - from).abs() {
        a
    } else {
        b
    }
}

/// The yaw of the flange's x axis.
pub(crate) fn flange_x_yaw(ee: &Isometry3<f64>) -> f64 {
    let x = ee.rotation * Vector3::x();
    x.y.atan2(x.x)
}

/// The expert's battery episode for `scene`, its imprecision drawn from `rng`.
pub fn battery(scene: &BatteryScene, rng: &mut Rng) -> Plan {
    let off = |rng: &mut Rng, half_xy: f64, half_z: f64| {
        Vector3::new(
            rng.symmetric(half_xy),
            rng.symmetric(half_xy),
            rng.symmetric(half_z),
        )
    };
    let cell = Vector3::from(scene.cell);
    let pick_yaw = nearest_yaw(scene.cell_yaw, flange_x_yaw(&scene.ee_start))
        + rng.symmetric(2f64.to_radians());
    // The pads' centres 3 mm above the cell's axis (their undersides 1 mm over the table).
    let pinch_at = cell + Vector3::new(0.0, 0.0, 0.003) + off(rng, 0.0015, 0.0005);
    let grasp = fingers_down(pick_yaw, pinch_at);
    let pre = fingers_down(
        pick_yaw,
        pinch_at + Vector3::new(0.0, 0.0, 0.06) + off(rng, 0.005, 0.005),
    );
    let lift = fingers_down(pick_yaw, pinch_at + Vector3::new(0.0, 0.0, 0.08));
    // Over the slot (its length along the world's y), the cell's underside above the lead-ins.
    let holder = Vector3::from(scene.holder);
    let place_yaw = nearest_yaw(FRAC_PI_2, pick_yaw) + rng.symmetric(1.5f64.to_radians());
    let over_slot = |dz: f64, noise: Vector3<f64>| {
        fingers_down(
            place_yaw,
            holder + Vector3::new(0.0, 0.0, WALL_TOP_M + 0.007 + 0.004 + dz) + noise,
        )
    };
    let carry = over_slot(0.05, off(rng, 0.01, 0.01));
    let place_noise = off(rng, 0.0015, 0.001);
    let place = over_slot(0.0, place_noise);
    // The push: the middle fingertip on the cell, 14 mm from its middle towards one end, then
    // towards the other, each pressed to 12 mm below where the top of a cell on the latches is
    // (the lead-ins stop the pad a few millimetres down: the arm's 2000 N/m then pushes with up
    // to about 20 N). Pushed at its middle, a cell tipped: one end in, the other on the latches.
    let along_slot = Vector3::new(place_yaw.cos(), place_yaw.sin(), 0.0);
    let pad_on_cell = |along: f64, depth: f64| {
        let mut at = holder + place_noise + along * along_slot;
        at.z = holder.z + ON_LATCHES_M + 0.007 + PAD_RADIUS_M - depth;
        fingers_down_at(place_yaw, at, Vector3::from(MIDDLE_TIP))
    };
    let ends = [0.014, -0.014];

    let dur = |rng: &mut Rng, nominal: f64| nominal * (0.85 + 0.4 * rng.unit());
    let (wide, pinched, pressing) = (pinch_hand(0.3), pinch_hand(0.1), press_hand());
    let mut keys = Vec::new();
    let mut t = 0.0;
    let mut key = |t: f64, ee: Isometry3<f64>, hand| keys.push(Key { t_s: t, ee, hand });
    key(t, scene.ee_start, [0.0; HAND_ACTUATED]);
    t += 0.3 + 0.7 * rng.unit();
    key(t, scene.ee_start, [0.0; HAND_ACTUATED]);
    t += dur(rng, 3.5);
    key(t, pre, wide);
    t += dur(rng, 2.0);
    key(t, grasp, wide);
    t += dur(rng, 0.4);
    key(t, grasp, wide);
    t += dur(rng, 1.0);
    key(t, grasp, pinched);
    t += dur(rng, 0.4);
    key(t, grasp, pinched);
    t += dur(rng, 1.5);
    key(t, lift, pinched);
    t += dur(rng, 3.0);
    key(t, carry, pinched);
    t += dur(rng, 1.5);
    key(t, place, pinched);
    t += dur(rng, 0.5);
    key(t, place, pinched);
    // Let go: the cell drops onto the latches.
    t += dur(rng, 0.6);
    key(t, place, wide);
    t += 0.5;
    key(t, place, wide);
    for along in ends {
        t += dur(rng, 0.8);
        key(t, pad_on_cell(along, -0.015), pressing);
        t += dur(rng, 0.7);
        key(t, pad_on_cell(along, 0.012), pressing);
        t += dur(rng, 0.3);
        key(t, pad_on_cell(along, 0.012), pressing);
    }
    // Last, both ends at once under the index and ring fingertips (12 mm either side of the
    // middle): a cell the single pushes left tipped, one end in, goes home level.
    let two_pads = |depth: f64| {
        let mut at = holder + place_noise;
        at.z = holder.z + ON_LATCHES_M + 0.007 + PAD_RADIUS_M - depth;
        fingers_down(place_yaw, at)
    };
    let both = pinch_hand(-0.12);
    t += dur(rng, 0.8);
    key(t, two_pads(-0.015), both);
    t += dur(rng, 0.7);
    key(t, two_pads(0.012), both);
    t += dur(rng, 0.3);
    key(t, two_pads(0.012), both);
    let retreat = two_pads(-0.12);
    t += dur(rng, 1.5);
    key(t, retreat, both);
    t += 1.5;
    key(t, retreat, both);
    Plan { keys }
}
