use nalgebra::Isometry3;

use crate::ImpedanceGains;

/// What the law tracks: a TCP pose in the arm base frame and the gains to track it with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianTarget {
    pub ee_in_base: Isometry3<f64>,
    pub gains: ImpedanceGains,
}

impl CartesianTarget {
    pub fn new(ee_in_base: Isometry3<f64>, gains: ImpedanceGains) -> Self {
        Self { ee_in_base, gains }
    }

    /// A valid pose (see [`is_pose_valid`]) and finite gains.
    pub fn is_valid(&self) -> bool {
        is_pose_valid(&self.ee_in_base) && self.gains.is_finite()
    }
}

/// How far a quaternion's norm may be from 1 and still be taken as a rotation.
const UNIT_NORM_TOLERANCE: f64 = 1e-6;

/// Finite translation and quaternion, and the quaternion of unit norm: `UnitQuaternion` does
/// not guarantee it (`new_unchecked`, or `new_normalize` of a quaternion whose norm overflows
/// or vanishes, gives a finite zero quaternion), and a zero one makes every rotation built on
/// it meaningless.
pub(crate) fn is_pose_valid(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite())
        && (pose.rotation.coords.norm() - 1.0).abs() <= UNIT_NORM_TOLERANCE
}
