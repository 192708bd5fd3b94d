//! The pose representation of the mimic-one policy (docs/architecture.md section 7).
//!
//! - Relative poses: every pose is expressed in the frame of the last observed end-effector pose
//!   `P_t = (T_t, R_t)`: `T_rel = R_t^T (T_k - T_t)`, `R_rel = R_t^T R_k`, and back
//!   `T = T_t + R_t T_rel`, `R = R_t R_rel`.
//! - 6D rotations: the first two columns of `R`, laid out `[r1 (3), r2 (3)]`; back by
//!   Gram-Schmidt, so any non-degenerate 6 numbers (a network's output) give a proper rotation.
//! - Rows: one state or action row is `[t_rel (3), rot6d (6), hand (16)]`, the hand as absolute
//!   joint angles (the 16 actuated joints in `station_msgs::HAND_ACTUATED_NAMES` order).
//!
//! The policy server builds its state rows with [`encode_state_row`]; the executor turns chunk
//! rows back into absolute targets with [`decode_action_row`], always with the base pose the
//! chunk was computed from.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use station_msgs::{ACTION_DIM, HAND_ACTUATED, Pose};

pub use nalgebra;

/// Numbers of the arm part of a row: translation 3 + rotation 6D 6.
pub const ARM_DIM: usize = 9;
/// Where the parts of a row start.
pub const TRANSLATION_AT: usize = 0;
pub const ROT6D_AT: usize = 3;
pub const HAND_AT: usize = ARM_DIM;
pub const ROW_DIM: usize = ACTION_DIM;

const _: () = assert!(ARM_DIM + HAND_ACTUATED == ROW_DIM);

/// What the arm's poses of a sample (state and action rows) are expressed in: the recipe's
/// relative representation and the two the paper's ablation compares it with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionBase {
    /// The last observed end-effector pose, for state and actions (the recipe's).
    #[default]
    LastObserved,
    /// The robot's base frame: absolute poses.
    Absolute,
    /// Actions relative to the chunk's first commanded pose (state to the last observed pose),
    /// while inference, which cannot know that pose, decodes relative to the last observed one:
    /// the known bug (paper: a mismatch with the conditioning at inference).
    FirstCommanded,
}

impl ActionBase {
    pub const ALL: [ActionBase; 3] = [
        ActionBase::LastObserved,
        ActionBase::Absolute,
        ActionBase::FirstCommanded,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ActionBase::LastObserved => "last_observed",
            ActionBase::Absolute => "absolute",
            ActionBase::FirstCommanded => "first_commanded",
        }
    }

    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|b| b.name() == name)
    }

    /// The pose a server encodes its state rows in and the executor decodes the chunk with,
    /// given the last observed pose.
    pub fn serving_base(self, last_observed: &Isometry3<f64>) -> Isometry3<f64> {
        match self {
            ActionBase::Absolute => Isometry3::identity(),
            ActionBase::LastObserved | ActionBase::FirstCommanded => *last_observed,
        }
    }
}

/// How far a message quaternion's norm may be from 1 (rounding) before the pose is refused.
pub const UNIT_QUATERNION_TOLERANCE: f64 = 1e-3;

/// Columns shorter than this (or a second column this close to parallel to the first) do not
/// define a rotation.
const DEGENERATE_NORM: f64 = 1e-9;

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ReprError {
    #[error("6D rotation {0:?} is degenerate (a zero column or two parallel columns)")]
    DegenerateRot6d([f64; 6]),
    #[error("row element {index} is not finite ({value})")]
    NotFinite { index: usize, value: f64 },
    #[error("pose {0:?} is not finite or its quaternion is not a unit one")]
    BadPose(Pose),
}

fn degenerate(norm: f64) -> bool {
    norm.is_nan() || norm <= DEGENERATE_NORM
}

/// `pose` expressed in the frame of `base`: `T_rel = R_t^T (T_k - T_t)`, `R_rel = R_t^T R_k`.
pub fn relative(base: &Isometry3<f64>, pose: &Isometry3<f64>) -> Isometry3<f64> {
    let r_t_inv = base.rotation.inverse();
    let t_rel = r_t_inv * (pose.translation.vector - base.translation.vector);
    Isometry3::from_parts(Translation3::from(t_rel), r_t_inv * pose.rotation)
}

/// Back to the base frame: `T = T_t + R_t T_rel`, `R = R_t R_rel`.
pub fn absolute(base: &Isometry3<f64>, rel: &Isometry3<f64>) -> Isometry3<f64> {
    let t = base.translation.vector + base.rotation * rel.translation.vector;
    Isometry3::from_parts(Translation3::from(t), base.rotation * rel.rotation)
}

/// The first two columns of the rotation matrix, `[r1, r2]`.
pub fn rot6d_from_rotation(r: &Rotation3<f64>) -> [f64; 6] {
    let m = r.matrix();
    [
        m[(0, 0)],
        m[(1, 0)],
        m[(2, 0)],
        m[(0, 1)],
        m[(1, 1)],
        m[(2, 1)],
    ]
}

pub fn rot6d_from_quaternion(q: &UnitQuaternion<f64>) -> [f64; 6] {
    rot6d_from_rotation(&q.to_rotation_matrix())
}

/// Gram-Schmidt: `b1 = a1 / |a1|`, `b2 = (a2 - (b1.a2) b1) / |..|`, `b3 = b1 x b2`.
pub fn rotation_from_rot6d(d: &[f64; 6]) -> Result<Rotation3<f64>, ReprError> {
    let a1 = Vector3::new(d[0], d[1], d[2]);
    let a2 = Vector3::new(d[3], d[4], d[5]);
    let n1 = a1.norm();
    if degenerate(n1) {
        return Err(ReprError::DegenerateRot6d(*d));
    }
    let b1 = a1 / n1;
    let u2 = a2 - b1 * b1.dot(&a2);
    let n2 = u2.norm();
    if degenerate(n2) {
        return Err(ReprError::DegenerateRot6d(*d));
    }
    let b2 = u2 / n2;
    let b3 = b1.cross(&b2);
    Ok(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        b1, b2, b3,
    ])))
}

pub fn quaternion_from_rot6d(d: &[f64; 6]) -> Result<UnitQuaternion<f64>, ReprError> {
    rotation_from_rot6d(d).map(|r| UnitQuaternion::from_rotation_matrix(&r))
}

/// A message pose as an isometry, checked: every number finite and the quaternion a unit one
/// within [`UNIT_QUATERNION_TOLERANCE`] (then normalised: messages carry rounded ones). The one
/// conversion from the wire for the whole station.
pub fn isometry_from_pose(p: &Pose) -> Result<Isometry3<f64>, ReprError> {
    let [x, y, z, w] = p.orientation_xyzw;
    let finite = p
        .position_m
        .iter()
        .chain(&p.orientation_xyzw)
        .all(|v| v.is_finite());
    let q = nalgebra::Quaternion::new(w, x, y, z);
    if !finite || (q.norm() - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
        return Err(ReprError::BadPose(*p));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(p.position_m[0], p.position_m[1], p.position_m[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// An isometry as a message pose (`[x, y, z, w]` quaternion order): the conversion to the wire.
pub fn pose_from_isometry(iso: &Isometry3<f64>) -> Pose {
    let q = iso.rotation.quaternion();
    let t = iso.translation.vector;
    Pose {
        position_m: [t.x, t.y, t.z],
        orientation_xyzw: [q.i, q.j, q.k, q.w],
    }
}

/// The arm part of a row: `[t_rel, rot6d]` of `pose` relative to `base`.
pub fn encode_arm(base: &Isometry3<f64>, pose: &Isometry3<f64>) -> [f64; ARM_DIM] {
    let rel = relative(base, pose);
    let mut out = [0.0; ARM_DIM];
    out[..3].copy_from_slice(rel.translation.vector.as_slice());
    out[ROT6D_AT..ARM_DIM].copy_from_slice(&rot6d_from_quaternion(&rel.rotation));
    out
}

/// The absolute pose of an arm part `[t_rel, rot6d]` relative to `base`.
pub fn decode_arm(
    base: &Isometry3<f64>,
    arm: &[f64; ARM_DIM],
) -> Result<Isometry3<f64>, ReprError> {
    let mut rot6d = [0.0; 6];
    rot6d.copy_from_slice(&arm[ROT6D_AT..ARM_DIM]);
    let r = quaternion_from_rot6d(&rot6d)?;
    let rel = Isometry3::from_parts(Translation3::new(arm[0], arm[1], arm[2]), r);
    Ok(absolute(base, &rel))
}

/// One state row: the observed EE `pose` relative to `base` (the last observed pose) and the
/// absolute hand joint angles.
pub fn encode_state_row(
    base: &Isometry3<f64>,
    pose: &Isometry3<f64>,
    hand_rad: &[f64; HAND_ACTUATED],
) -> [f64; ROW_DIM] {
    let mut row = [0.0; ROW_DIM];
    row[..ARM_DIM].copy_from_slice(&encode_arm(base, pose));
    row[HAND_AT..].copy_from_slice(hand_rad);
    row
}

/// [`encode_state_row`] on message poses.
pub fn encode_state_row_pose(
    base: &Pose,
    pose: &Pose,
    hand_rad: &[f64; HAND_ACTUATED],
) -> Result<[f64; ROW_DIM], ReprError> {
    Ok(encode_state_row(
        &isometry_from_pose(base)?,
        &isometry_from_pose(pose)?,
        hand_rad,
    ))
}

/// One action row of a chunk back to the absolute EE target and the hand joint angles. A row
/// with a non-finite number or a degenerate rotation is refused, never turned into a target.
pub fn decode_action_row(
    base: &Isometry3<f64>,
    row: &[f32; ROW_DIM],
) -> Result<(Isometry3<f64>, [f64; HAND_ACTUATED]), ReprError> {
    let mut wide = [0.0f64; ROW_DIM];
    for (i, (w, &v)) in wide.iter_mut().zip(row).enumerate() {
        if !v.is_finite() {
            return Err(ReprError::NotFinite {
                index: i,
                value: v as f64,
            });
        }
        *w = v as f64;
    }
    let mut arm = [0.0; ARM_DIM];
    arm.copy_from_slice(&wide[..ARM_DIM]);
    let pose = decode_arm(base, &arm)?;
    let mut hand = [0.0; HAND_ACTUATED];
    hand.copy_from_slice(&wide[HAND_AT..]);
    Ok((pose, hand))
}

/// [`decode_action_row`] on message poses.
pub fn decode_action_row_pose(
    base: &Pose,
    row: &[f32; ROW_DIM],
) -> Result<(Pose, [f64; HAND_ACTUATED]), ReprError> {
    let (iso, hand) = decode_action_row(&isometry_from_pose(base)?, row)?;
    Ok((pose_from_isometry(&iso), hand))
}

/// An action row from an absolute target (what a teleop recording turns into training data),
/// rounded to the chunk's f32.
pub fn encode_action_row(
    base: &Isometry3<f64>,
    target: &Isometry3<f64>,
    hand_rad: &[f64; HAND_ACTUATED],
) -> [f32; ROW_DIM] {
    encode_state_row(base, target, hand_rad).map(|v| v as f32)
}
