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

    /// Finite pose (translation and quaternion) and finite gains.
    pub fn is_finite(&self) -> bool {
        is_pose_finite(&self.ee_in_base) && self.gains.is_finite()
    }
}

pub(crate) fn is_pose_finite(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite())
}
