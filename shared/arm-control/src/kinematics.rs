//! Panda forward kinematics and geometric Jacobian from Franka's modified (Craig) DH table.
//!
//! Frame `i` is reached from frame `i-1` by `RotX(alpha) TransX(a) RotZ(q_i) TransZ(d)`; joint `i`
//! turns about the z axis of frame `i`. These are exactly the body frames `link1..link7` of the
//! MuJoCo Menagerie `franka_emika_panda` model (body `pos = (a, -sin(alpha) d, cos(alpha) d)`,
//! `quat = RotX(alpha)`), with `link0` = base, and the flange = menagerie `link8` in `panda.xml`.
//! Menagerie's `panda_nohand.xml` `attachment` frame is the flange turned 135 deg about its z;
//! Franka's `O_T_EE` with the Franka Hand is the flange turned -45 deg about z (and 0.1034 m out).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::types::{Matrix6x7, Vector7};
use std::f64::consts::FRAC_PI_2;

pub use crate::limits::{DQ_MAX, Q_MAX, Q_MIN, TAU_MAX};

/// One row of the modified DH table (metres, radians).
#[derive(Debug, Clone, Copy)]
pub(crate) struct DhRow {
    a: f64,
    pub(crate) d: f64,
    alpha: f64,
}

pub(crate) const JOINT_DH: [DhRow; 7] = [
    DhRow {
        a: 0.0,
        d: 0.333,
        alpha: 0.0,
    },
    DhRow {
        a: 0.0,
        d: 0.0,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        a: 0.0,
        d: 0.316,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: 0.0825,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: -0.0825,
        d: 0.384,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        a: 0.0,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: 0.088,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
];

pub(crate) const FLANGE_DH: DhRow = DhRow {
    a: 0.0,
    d: 0.107,
    alpha: 0.0,
};

/// Frame `i` in frame `i-1` for joint angle `q`.
pub(crate) fn link_in_parent(row: &DhRow, q: f64) -> Isometry3<f64> {
    let (sin_alpha, cos_alpha) = row.alpha.sin_cos();
    let translation = Translation3::new(row.a, -sin_alpha * row.d, cos_alpha * row.d);
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), row.alpha)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q);
    Isometry3::from_parts(translation, rotation)
}

/// Panda kinematics with a tool centre point fixed to the flange.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PandaKinematics {
    /// The TCP in the flange frame; identity means the TCP is the flange.
    pub tcp_in_flange: Isometry3<f64>,
}

impl Default for PandaKinematics {
    fn default() -> Self {
        Self {
            tcp_in_flange: Isometry3::identity(),
        }
    }
}

impl PandaKinematics {
    pub fn with_tcp(tcp_in_flange: Isometry3<f64>) -> Self {
        Self { tcp_in_flange }
    }

    /// The flange (menagerie `link8`) in the base (`link0`) frame.
    pub fn flange_in_base(&self, q: &Vector7) -> Isometry3<f64> {
        let mut link_in_base = Isometry3::identity();
        for (row, &angle) in JOINT_DH.iter().zip(q.iter()) {
            link_in_base *= link_in_parent(row, angle);
        }
        link_in_base * link_in_parent(&FLANGE_DH, 0.0)
    }

    /// The TCP in the base frame.
    pub fn tcp_in_base(&self, q: &Vector7) -> Isometry3<f64> {
        self.flange_in_base(q) * self.tcp_in_flange
    }

    /// Geometric Jacobian of the TCP in the base frame: rows 0..3 linear velocity of the TCP
    /// point, rows 3..6 angular velocity, both in base coordinates.
    pub fn tcp_jacobian_in_base(&self, q: &Vector7) -> Matrix6x7 {
        self.tcp_pose_and_jacobian(q).1
    }

    /// TCP pose and Jacobian in one pass over the chain (what the loop calls every tick).
    pub fn tcp_pose_and_jacobian(&self, q: &Vector7) -> (Isometry3<f64>, Matrix6x7) {
        let mut joint_axes_in_base = [Vector3::zeros(); 7];
        let mut joint_origins_in_base = [Vector3::zeros(); 7];
        let mut link_in_base = Isometry3::identity();
        for (i, (row, &angle)) in JOINT_DH.iter().zip(q.iter()).enumerate() {
            link_in_base *= link_in_parent(row, angle);
            joint_axes_in_base[i] = link_in_base.rotation * Vector3::z();
            joint_origins_in_base[i] = link_in_base.translation.vector;
        }
        let tcp_in_base = link_in_base * link_in_parent(&FLANGE_DH, 0.0) * self.tcp_in_flange;
        let tcp_position = tcp_in_base.translation.vector;

        let mut jacobian = Matrix6x7::zeros();
        for i in 0..7 {
            let axis = joint_axes_in_base[i];
            let linear = axis.cross(&(tcp_position - joint_origins_in_base[i]));
            jacobian.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
            jacobian.fixed_view_mut::<3, 1>(3, i).copy_from(&axis);
        }
        (tcp_in_base, jacobian)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::TestRng;
    use nalgebra::{Matrix3, Quaternion, Vector6};
    use std::f64::consts::FRAC_PI_4;

    pub(crate) fn home_q() -> Vector7 {
        Vector7::from([0.0, 0.0, 0.0, -FRAC_PI_2, 0.0, FRAC_PI_2, FRAC_PI_4])
    }

    fn random_q(rng: &mut TestRng) -> Vector7 {
        Vector7::from_fn(|i, _| rng.uniform(Q_MIN[i], Q_MAX[i]))
    }

    /// Franka's "ready" pose (franka_ros / libfranka examples move here).
    pub(crate) fn ready_q() -> Vector7 {
        Vector7::from([
            0.0,
            -FRAC_PI_4,
            0.0,
            -3.0 * FRAC_PI_4,
            0.0,
            FRAC_PI_2,
            FRAC_PI_4,
        ])
    }

    #[test]
    fn flange_at_home_and_ready_poses() {
        let kinematics = PandaKinematics::default();
        // Menagerie's `home` keyframe (up to q7's sign): forearm horizontal. x = a4 + d5 + a7,
        // z = d1 + d3 - a5 - flange d.
        let home = kinematics.flange_in_base(&home_q());
        let p = home.translation.vector;
        assert!(
            (p - Vector3::new(0.5545, 0.0, 0.6245)).norm() < 1e-12,
            "{p}"
        );
        // The ready pose is where the documented x = 0.307, z = 0.59 flange lies.
        let ready = kinematics.flange_in_base(&ready_q());
        let p = ready.translation.vector;
        assert!(
            (p - Vector3::new(0.306891, 0.0, 0.590282)).norm() < 1e-6,
            "{p}"
        );
        for flange in [home, ready] {
            let r = flange.rotation.to_rotation_matrix();
            // Flange z points straight down; with q7 = pi/4 its x axis lies at -45 deg from base x.
            assert!((r * Vector3::z() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
            let s = FRAC_PI_4.sin();
            assert!(
                (r * Vector3::x() - Vector3::new(s, -s, 0.0)).norm() < 1e-12,
                "{}",
                r.matrix()
            );
            // Franka's O_T_EE for the hand is the flange turned -45 deg about z: axes x, -y, -z.
            let hand = flange * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -FRAC_PI_4);
            let expected = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
            assert!((hand.rotation.to_rotation_matrix().matrix() - expected).norm() < 1e-12);
        }
        println!(
            "flange at home q: {}, at ready q: {}",
            home.translation.vector.transpose(),
            ready.translation.vector.transpose()
        );
    }

    /// The menagerie body chain, written as its XML states it (pos, quat w x y z), as an
    /// independent check that our frames are MuJoCo's frames.
    fn menagerie_link8_in_world(q: &Vector7) -> Isometry3<f64> {
        let bodies: [([f64; 3], [f64; 4]); 8] = [
            ([0.0, 0.0, 0.333], [1.0, 0.0, 0.0, 0.0]),
            ([0.0, 0.0, 0.0], [1.0, -1.0, 0.0, 0.0]),
            ([0.0, -0.316, 0.0], [1.0, 1.0, 0.0, 0.0]),
            ([0.0825, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]),
            ([-0.0825, 0.384, 0.0], [1.0, -1.0, 0.0, 0.0]),
            ([0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]),
            ([0.088, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]),
            ([0.0, 0.0, 0.107], [1.0, 0.0, 0.0, 0.0]),
        ];
        let mut pose = Isometry3::identity();
        for (i, (pos, quat)) in bodies.iter().enumerate() {
            let rotation =
                UnitQuaternion::new_normalize(Quaternion::new(quat[0], quat[1], quat[2], quat[3]));
            pose *= Isometry3::from_parts(Translation3::new(pos[0], pos[1], pos[2]), rotation);
            if i < 7 {
                pose *= UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i]);
            }
        }
        pose
    }

    #[test]
    fn frames_match_the_menagerie_body_chain() {
        let mut rng = TestRng::new(7);
        let kinematics = PandaKinematics::default();
        for _ in 0..50 {
            let q = random_q(&mut rng);
            let ours = kinematics.flange_in_base(&q);
            let theirs = menagerie_link8_in_world(&q);
            assert!((ours.translation.vector - theirs.translation.vector).norm() < 1e-12);
            assert!(ours.rotation.angle_to(&theirs.rotation) < 1e-9);
        }
    }

    #[test]
    fn tcp_offset_is_applied_in_the_flange_frame() {
        let offset = Isometry3::translation(0.0, 0.0, 0.1034);
        let tcp = PandaKinematics::with_tcp(offset).tcp_in_base(&home_q());
        assert!(
            (tcp.translation.vector - Vector3::new(0.5545, 0.0, 0.6245 - 0.1034)).norm() < 1e-12
        );
    }

    #[test]
    fn jacobian_matches_finite_differences_of_fk() {
        let mut rng = TestRng::new(42);
        let tcp = Isometry3::from_parts(
            Translation3::new(0.01, -0.02, 0.1034),
            UnitQuaternion::from_euler_angles(0.1, 0.2, -0.3),
        );
        for kinematics in [PandaKinematics::default(), PandaKinematics::with_tcp(tcp)] {
            for _ in 0..50 {
                let q = random_q(&mut rng);
                let (pose, jacobian) = kinematics.tcp_pose_and_jacobian(&q);
                assert!(
                    (pose.to_homogeneous() - kinematics.tcp_in_base(&q).to_homogeneous()).norm()
                        < 1e-12
                );
                let h = 1e-6;
                for i in 0..7 {
                    let mut q_plus = q;
                    let mut q_minus = q;
                    q_plus[i] += h;
                    q_minus[i] -= h;
                    let plus = kinematics.tcp_in_base(&q_plus);
                    let minus = kinematics.tcp_in_base(&q_minus);
                    let linear = (plus.translation.vector - minus.translation.vector) / (2.0 * h);
                    let angular =
                        (plus.rotation * minus.rotation.inverse()).scaled_axis() / (2.0 * h);
                    let numeric = Vector6::new(
                        linear.x, linear.y, linear.z, angular.x, angular.y, angular.z,
                    );
                    let analytic = jacobian.column(i);
                    assert!(
                        (numeric - analytic).amax() < 1e-6,
                        "joint {i}: {numeric} vs {analytic}"
                    );
                }
            }
        }
    }

    #[test]
    fn limits_are_ordered_and_home_is_inside() {
        let q = home_q();
        for i in 0..7 {
            assert!(Q_MIN[i] < q[i] && q[i] < Q_MAX[i]);
        }
        assert!(TAU_MAX.iter().zip(DQ_MAX).all(|(t, v)| *t > 0.0 && v > 0.0));
    }
}
