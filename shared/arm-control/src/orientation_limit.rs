//! The orientation counterpart of the workspace box: a cone the TCP's approach axis (its z)
//! must stay in, around a base-frame direction (default: straight down).
//!
//! Why a cone on one axis and not a bound on the whole rotation: the turn about the approach
//! axis (J7 and J1) is bounded by the joint limits already and is what a grasp needs freely;
//! what the box cannot stop is the hand pointing up and back at the arm, the table's far side
//! or the operator. The clamp turns the axis the least way onto the cone, so the turn about the
//! axis is kept.

use nalgebra::{Unit, UnitQuaternion, Vector3};

use crate::error::ConfigError;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientationCone {
    /// The cone's centre, base frame.
    centre_in_base: Unit<Vector3<f64>>,
    /// Largest angle between the TCP's z axis and the centre, rad.
    max_angle_rad: f64,
}

impl OrientationCone {
    pub fn new(centre_in_base: Vector3<f64>, max_angle_rad: f64) -> Result<Self, ConfigError> {
        let norm = centre_in_base.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return Err(ConfigError::NotFinite {
                field: "orientation cone centre (a non-zero direction)",
            });
        }
        if !(max_angle_rad.is_finite()
            && max_angle_rad > 0.0
            && max_angle_rad <= std::f64::consts::PI)
        {
            return Err(ConfigError::NotPositive {
                field: "orientation cone max_angle_rad (at most pi)",
                value: max_angle_rad,
            });
        }
        Ok(Self {
            centre_in_base: Unit::new_unchecked(centre_in_base / norm),
            max_angle_rad,
        })
    }

    pub fn max_angle_rad(&self) -> f64 {
        self.max_angle_rad
    }

    /// Angle between the TCP's z axis of `rotation` and the cone's centre, rad.
    pub fn angle_rad(&self, rotation: &UnitQuaternion<f64>) -> f64 {
        let axis = rotation * Vector3::z();
        let centre = self.centre_in_base.into_inner();
        axis.cross(&centre).norm().atan2(axis.dot(&centre))
    }

    pub fn contains(&self, rotation: &UnitQuaternion<f64>) -> bool {
        self.angle_rad(rotation) <= self.max_angle_rad
    }

    /// `rotation` turned the least way that brings its z axis onto the cone (unchanged when
    /// inside). An axis opposite the centre turns about the base x axis.
    pub fn clamp(&self, rotation: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let excess_rad = self.angle_rad(rotation) - self.max_angle_rad;
        if excess_rad <= 0.0 {
            return *rotation;
        }
        let axis = rotation * Vector3::z();
        let turn = axis.cross(&self.centre_in_base.into_inner());
        let turn_axis = Unit::try_new(turn, 1e-12).unwrap_or_else(Vector3::x_axis);
        UnitQuaternion::from_axis_angle(&turn_axis, excess_rad) * rotation
    }
}

impl Default for OrientationCone {
    /// The TCP's z axis at most 120 degrees from straight down: the hand may point 30 degrees
    /// above the horizon (a side grasp has it level), never up and back over the arm.
    fn default() -> Self {
        Self {
            centre_in_base: -Vector3::z_axis(),
            max_angle_rad: 120f64.to_radians(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn tilted(angle: f64, yaw: f64) -> UnitQuaternion<f64> {
        // Pointing down, turned `yaw` about its axis, then tilted `angle` about base y.
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
    }

    #[test]
    fn inside_is_kept_and_outside_lands_on_the_cone_keeping_the_turn_about_the_axis() {
        let cone = OrientationCone::new(-Vector3::z(), FRAC_PI_2).unwrap();
        let inside = tilted(1.0, 0.3);
        assert!(cone.contains(&inside));
        assert_eq!(cone.clamp(&inside), inside);
        let outside = tilted(2.5, 0.3);
        assert!((cone.angle_rad(&outside) - 2.5).abs() < 1e-12);
        let clamped = cone.clamp(&outside);
        assert!((cone.angle_rad(&clamped) - FRAC_PI_2).abs() < 1e-12);
        // The least turn: about base y, by the excess; the same as tilting less.
        assert!(clamped.angle_to(&tilted(FRAC_PI_2, 0.3)) < 1e-12);
        assert!((clamped.angle_to(&outside) - (2.5 - FRAC_PI_2)).abs() < 1e-12);
    }

    #[test]
    fn straight_up_is_clamped_and_bad_cones_are_refused() {
        let cone = OrientationCone::default();
        let up = UnitQuaternion::identity();
        assert!((cone.angle_rad(&up) - PI).abs() < 1e-12);
        let clamped = cone.clamp(&up);
        assert!((cone.angle_rad(&clamped) - cone.max_angle_rad()).abs() < 1e-12);
        assert!(OrientationCone::new(Vector3::zeros(), 1.0).is_err());
        assert!(OrientationCone::new(-Vector3::z(), f64::NAN).is_err());
        assert!(OrientationCone::new(-Vector3::z(), 4.0).is_err());
    }
}
