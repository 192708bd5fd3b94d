//! Quaternion helpers that cannot panic (nalgebra's `slerp` panics on nearly equal inputs).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Below this angle between the quaternions (4D), slerp degenerates: use normalised lerp.
const NLERP_DOT_THRESHOLD: f64 = 0.9995;

/// Spherical interpolation along the shorter arc; `t = 0` gives `from`, `t = 1` gives `to`
/// (up to the sign of the quaternion, which is the same rotation).
pub fn slerp_shortest(
    from: &UnitQuaternion<f64>,
    to: &UnitQuaternion<f64>,
    t: f64,
) -> UnitQuaternion<f64> {
    let a = from.coords;
    let mut b = to.coords;
    let mut dot = a.dot(&b);
    if dot < 0.0 {
        b = -b;
        dot = -dot;
    }
    let coords = if dot > NLERP_DOT_THRESHOLD {
        a + (b - a) * t
    } else {
        let angle = dot.acos();
        let sin_angle = angle.sin();
        a * (((1.0 - t) * angle).sin() / sin_angle) + b * ((t * angle).sin() / sin_angle)
    };
    UnitQuaternion::new_normalize(Quaternion::from(coords))
}

/// Orientation error of `current` with respect to `desired`, in the base frame, with SERL's
/// convention: the vector part of `current^-1 desired`, rotated to base and negated, so it
/// points like `current - desired` (the law applies `-K e`). Its norm is `sin(angle / 2)`, not
/// the angle: for small errors the effective stiffness per radian is half the nominal one.
pub fn orientation_error_in_base(
    current: &UnitQuaternion<f64>,
    desired: &UnitQuaternion<f64>,
) -> Vector3<f64> {
    let mut current_coords = current.coords;
    if desired.coords.dot(&current_coords) < 0.0 {
        current_coords = -current_coords;
    }
    let current_same_hemisphere = UnitQuaternion::new_unchecked(Quaternion::from(current_coords));
    let error_in_current = current_same_hemisphere.inverse() * desired;
    -(current_same_hemisphere * error_in_current.imag())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn about_z(angle: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle)
    }

    #[test]
    fn slerp_endpoints_and_midpoint() {
        let a = about_z(0.0);
        let b = about_z(FRAC_PI_2);
        assert!(slerp_shortest(&a, &b, 0.0).angle_to(&a) < 1e-12);
        assert!(slerp_shortest(&a, &b, 1.0).angle_to(&b) < 1e-12);
        assert!(slerp_shortest(&a, &b, 0.5).angle_to(&about_z(FRAC_PI_2 / 2.0)) < 1e-12);
    }

    #[test]
    fn slerp_takes_shorter_arc_and_survives_equal_inputs() {
        let a = about_z(0.1);
        let b_flipped = UnitQuaternion::new_unchecked(-about_z(0.3).into_inner());
        assert!(slerp_shortest(&a, &b_flipped, 0.5).angle_to(&about_z(0.2)) < 1e-12);
        let same = slerp_shortest(&a, &a, 0.3);
        assert!(same.angle_to(&a) < 1e-12);
        let almost = about_z(0.1 + 1e-15);
        assert!(slerp_shortest(&a, &almost, 0.5).angle_to(&a) < 1e-12);
        let opposite = slerp_shortest(&about_z(0.0), &about_z(PI), 0.5);
        assert!(opposite.angle_to(&about_z(FRAC_PI_2)) < 1e-9);
    }

    #[test]
    fn orientation_error_points_from_desired_to_current_in_base() {
        // Current is rotated +0.2 rad about base z from desired, with a base tilt so body and
        // base frames differ.
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 2.0);
        let desired = tilt;
        let current = about_z(0.2) * tilt;
        let e = orientation_error_in_base(&current, &desired);
        assert!(
            (e - Vector3::new(0.0, 0.0, (0.1f64).sin())).norm() < 1e-12,
            "{e}"
        );
        let flipped = UnitQuaternion::new_unchecked(-current.into_inner());
        assert!((orientation_error_in_base(&flipped, &desired) - e).norm() < 1e-12);
    }
}
