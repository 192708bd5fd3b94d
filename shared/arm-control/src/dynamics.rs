//! The Panda's Coriolis and centrifugal torque `C(q, dq) dq`, which SERL's controller adds to its
//! law (libfranka's `Model::coriolis`). We cannot run the robot's own model library (a binary for
//! the robot's architecture that FCI hands out), so it is computed here from the published
//! identified parameters of Gaz et al. 2019, "Dynamic Identification of the Franka Emika Panda
//! Robot" (the ones of franka_ros's `franka_panda_description` and of the MuJoCo Menagerie model
//! our sim follows), plus the payload on the flange.
//!
//! Recursive Newton-Euler in the link frames of [`crate::kinematics`] with zero gravity and zero
//! joint acceleration: two passes over the chain, fixed-size types only, no allocation.
//! Gravity is left out on purpose: the robot compensates it itself (with the load of `SetLoad`).

use nalgebra::{Matrix3, Vector3};

use crate::kinematics::{FLANGE_DH, JOINT_DH, link_in_parent};
use crate::types::{Matrix7, Vector7};

/// A rigid body in its own frame: mass, centre of mass, inertia about the centre of mass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyInertia {
    pub mass_kg: f64,
    pub com_m: Vector3<f64>,
    pub inertia_kg_m2: Matrix3<f64>,
}

impl RigidBodyInertia {
    /// From MuJoCo's `fullinertia` order: ixx, iyy, izz, ixy, ixz, iyz.
    pub fn new(mass_kg: f64, com_m: [f64; 3], full_inertia: [f64; 6]) -> Self {
        let [xx, yy, zz, xy, xz, yz] = full_inertia;
        Self {
            mass_kg,
            com_m: Vector3::from(com_m),
            inertia_kg_m2: Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz),
        }
    }

    /// The two bodies as one (both in the same frame), by the parallel axis theorem.
    pub fn combined(&self, other: &RigidBodyInertia) -> RigidBodyInertia {
        let mass_kg = self.mass_kg + other.mass_kg;
        if mass_kg <= 0.0 {
            return *self;
        }
        let com_m = (self.com_m * self.mass_kg + other.com_m * other.mass_kg) / mass_kg;
        let about_com = |body: &RigidBodyInertia| {
            let r = body.com_m - com_m;
            body.inertia_kg_m2
                + (Matrix3::identity() * r.norm_squared() - r * r.transpose()) * body.mass_kg
        };
        RigidBodyInertia {
            mass_kg,
            com_m,
            inertia_kg_m2: about_com(self) + about_com(other),
        }
    }

    pub fn is_finite(&self) -> bool {
        self.mass_kg.is_finite()
            && self.com_m.iter().all(|v| v.is_finite())
            && self.inertia_kg_m2.iter().all(|v| v.is_finite())
    }
}

/// What hangs on the flange (the hand), in the flange frame: for the robot (`SetLoad`) and for our
/// Coriolis model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Payload {
    pub mass_kg: f64,
    pub com_in_flange_m: [f64; 3],
    /// About the centre of mass, flange axes: ixx, iyy, izz, ixy, ixz, iyz.
    pub inertia_kg_m2: [f64; 6],
}

impl Payload {
    pub const NONE: Payload = Payload {
        mass_kg: 0.0,
        com_in_flange_m: [0.0; 3],
        inertia_kg_m2: [0.0; 6],
    };

    /// The inertia about the centre of mass as a 3x3 matrix, column-major (libfranka's `I_load`).
    pub fn inertia_column_major(&self) -> [f64; 9] {
        let [xx, yy, zz, xy, xz, yz] = self.inertia_kg_m2;
        [xx, xy, xz, xy, yy, yz, xz, yz, zz]
    }
}

/// Gaz et al. 2019, per link in its own frame (`shared/sim-scene/models/panda.xml` has the same
/// numbers): mass, centre of mass, inertia about it (ixx, iyy, izz, ixy, ixz, iyz).
const PANDA_LINKS: [(f64, [f64; 3], [f64; 6]); 7] = [
    (
        4.970684,
        [0.003875, 0.002081, -0.04762],
        [0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169],
    ),
    (
        0.646926,
        [-0.003141, -0.02872, 0.003495],
        [0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704],
    ),
    (
        3.228604,
        [0.027518, 0.039252, -0.066502],
        [0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805],
    ),
    (
        3.587895,
        [-0.05317, 0.104419, 0.027454],
        [0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641],
    ),
    (
        1.225946,
        [-0.011953, 0.041065, -0.038437],
        [0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229],
    ),
    (
        1.666555,
        [0.060149, -0.014117, -0.010517],
        [0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341],
    ),
    (
        0.735522,
        [0.010517, -0.004252, 0.061597],
        [
            0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741,
        ],
    ),
];

/// The Panda's rigid-body model with a payload merged into link 7.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PandaDynamics {
    links: [RigidBodyInertia; 7],
}

impl Default for PandaDynamics {
    fn default() -> Self {
        Self::with_payload(&Payload::NONE)
    }
}

impl PandaDynamics {
    pub fn with_payload(payload: &Payload) -> Self {
        let mut links =
            PANDA_LINKS.map(|(mass, com, inertia)| RigidBodyInertia::new(mass, com, inertia));
        // The flange is link 7's frame moved along its z: the payload's centre of mass in link 7.
        let mut load = RigidBodyInertia::new(
            payload.mass_kg,
            payload.com_in_flange_m,
            payload.inertia_kg_m2,
        );
        load.com_m.z += FLANGE_DH.d;
        links[6] = links[6].combined(&load);
        Self { links }
    }

    pub fn links(&self) -> &[RigidBodyInertia; 7] {
        &self.links
    }

    /// `C(q, dq) dq`, Nm: the torque that keeps the arm on a path at speed `dq` without
    /// accelerating it, gravity excluded.
    pub fn coriolis(&self, q: &Vector7, dq: &Vector7) -> Vector7 {
        self.inverse_dynamics(q, dq, &Vector7::zeros())
    }

    /// The joint-space inertia matrix `M(q)` (armature and rotor inertia not included).
    pub fn mass_matrix(&self, q: &Vector7) -> Matrix7 {
        let mut m = Matrix7::zeros();
        for j in 0..7 {
            let unit = Vector7::from_fn(|i, _| if i == j { 1.0 } else { 0.0 });
            m.set_column(j, &self.inverse_dynamics(q, &Vector7::zeros(), &unit));
        }
        m
    }

    /// `M(q) ddq + C(q, dq) dq` by recursive Newton-Euler without gravity.
    fn inverse_dynamics(&self, q: &Vector7, dq: &Vector7, ddq: &Vector7) -> Vector7 {
        let z = Vector3::z();
        // Per link, in its own frame: the rotation from its parent's frame and its origin there.
        let mut rotation = [Matrix3::identity(); 7];
        let mut origin = [Vector3::zeros(); 7];
        let mut force = [Vector3::zeros(); 7];
        let mut torque = [Vector3::zeros(); 7];
        // The base does not move; velocities and accelerations of the previous link.
        let (mut omega, mut alpha, mut accel) =
            (Vector3::zeros(), Vector3::zeros(), Vector3::zeros());
        for i in 0..7 {
            let frame = link_in_parent(&JOINT_DH[i], q[i]);
            rotation[i] = *frame.rotation.to_rotation_matrix().matrix();
            origin[i] = frame.translation.vector;
            let to_link = rotation[i].transpose();
            let p = origin[i];
            let parent_omega = to_link * omega;
            let new_omega = parent_omega + z * dq[i];
            let new_alpha = to_link * alpha + parent_omega.cross(&(z * dq[i])) + z * ddq[i];
            accel = to_link * (accel + alpha.cross(&p) + omega.cross(&omega.cross(&p)));
            (omega, alpha) = (new_omega, new_alpha);
            let link = &self.links[i];
            let c = link.com_m;
            let com_accel = accel + alpha.cross(&c) + omega.cross(&omega.cross(&c));
            force[i] = com_accel * link.mass_kg;
            torque[i] = link.inertia_kg_m2 * alpha + omega.cross(&(link.inertia_kg_m2 * omega));
        }
        let mut tau = Vector7::zeros();
        let (mut child_force, mut child_torque) = (Vector3::zeros(), Vector3::zeros());
        for i in (0..7).rev() {
            let c = self.links[i].com_m;
            // The child's wrench at its origin, in this link's frame.
            let (f_child, n_child, p_child) = if i + 1 < 7 {
                (
                    rotation[i + 1] * child_force,
                    rotation[i + 1] * child_torque,
                    origin[i + 1],
                )
            } else {
                (Vector3::zeros(), Vector3::zeros(), Vector3::zeros())
            };
            let f = force[i] + f_child;
            let n = torque[i] + n_child + c.cross(&force[i]) + p_child.cross(&f_child);
            tau[i] = n.z;
            (child_force, child_torque) = (f, n);
        }
        tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::{Q_MAX, Q_MIN};
    use crate::test_rng::TestRng;

    fn random_q(rng: &mut TestRng) -> Vector7 {
        Vector7::from_fn(|i, _| rng.uniform(Q_MIN[i], Q_MAX[i]))
    }

    fn random_dq(rng: &mut TestRng) -> Vector7 {
        Vector7::from_fn(|_, _| rng.uniform(-2.0, 2.0))
    }

    fn hand() -> Payload {
        Payload {
            mass_kg: 0.7,
            com_in_flange_m: [0.005, 0.001, 0.077],
            inertia_kg_m2: [2.1e-3, 2.4e-3, 7.2e-4, -4e-5, 6e-5, 2e-5],
        }
    }

    /// `C(q, dq) dq` from the Christoffel symbols of `M(q)` (central differences):
    /// `c_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) dq_j dq_k`, a route independent of the
    /// velocity terms of the Newton-Euler recursion.
    fn christoffel_coriolis(dynamics: &PandaDynamics, q: &Vector7, dq: &Vector7) -> Vector7 {
        let h = 1e-6;
        let dm: [Matrix7; 7] = std::array::from_fn(|k| {
            let (mut plus, mut minus) = (*q, *q);
            plus[k] += h;
            minus[k] -= h;
            (dynamics.mass_matrix(&plus) - dynamics.mass_matrix(&minus)) / (2.0 * h)
        });
        Vector7::from_fn(|i, _| {
            let mut c = 0.0;
            for j in 0..7 {
                for k in 0..7 {
                    c += (dm[k][(i, j)] - 0.5 * dm[i][(j, k)]) * dq[j] * dq[k];
                }
            }
            c
        })
    }

    #[test]
    fn coriolis_matches_the_christoffel_symbols_of_the_mass_matrix() {
        let mut rng = TestRng::new(11);
        for dynamics in [
            PandaDynamics::default(),
            PandaDynamics::with_payload(&hand()),
        ] {
            for _ in 0..30 {
                let (q, dq) = (random_q(&mut rng), random_dq(&mut rng));
                let rnea = dynamics.coriolis(&q, &dq);
                let christoffel = christoffel_coriolis(&dynamics, &q, &dq);
                assert!(
                    (rnea - christoffel).amax() < 1e-6,
                    "q {q:?} dq {dq:?}: {rnea:?} vs {christoffel:?}"
                );
            }
        }
    }

    #[test]
    fn coriolis_is_zero_at_rest_and_quadratic_in_speed() {
        let mut rng = TestRng::new(3);
        let dynamics = PandaDynamics::with_payload(&hand());
        for _ in 0..20 {
            let (q, dq) = (random_q(&mut rng), random_dq(&mut rng));
            assert_eq!(dynamics.coriolis(&q, &Vector7::zeros()), Vector7::zeros());
            let once = dynamics.coriolis(&q, &dq);
            let thrice = dynamics.coriolis(&q, &(dq * 3.0));
            assert!((thrice - once * 9.0).amax() < 1e-9);
            // Coriolis forces do no work on their own: dq^T (1/2 dM/dt dq - C dq) = 0 means the
            // power of C dq equals half the rate of change of kinetic energy at fixed dq.
            let h = 1e-6;
            let kinetic = |q: &Vector7| 0.5 * dq.dot(&(dynamics.mass_matrix(q) * dq));
            let d_kinetic = (kinetic(&(q + dq * h)) - kinetic(&(q - dq * h))) / (2.0 * h);
            assert!((dq.dot(&once) - d_kinetic).abs() < 1e-6);
        }
    }

    #[test]
    fn the_mass_matrix_is_symmetric_positive_definite() {
        let mut rng = TestRng::new(5);
        let dynamics = PandaDynamics::with_payload(&hand());
        for _ in 0..20 {
            let m = dynamics.mass_matrix(&random_q(&mut rng));
            assert!((m - m.transpose()).amax() < 1e-12);
            assert!(m.cholesky().is_some());
        }
    }

    #[test]
    fn a_payload_merges_into_link_7_by_the_parallel_axis_theorem() {
        let point = |m: f64, z: f64| RigidBodyInertia::new(m, [0.0, 0.0, z], [0.0; 6]);
        let both = point(1.0, 0.0).combined(&point(1.0, 1.0));
        assert_eq!(both.mass_kg, 2.0);
        assert!((both.com_m.z - 0.5).abs() < 1e-12);
        // Two 1 kg points 0.5 m from the centre: 0.5 kg m^2 about x and y, none about z.
        assert!((both.inertia_kg_m2[(0, 0)] - 0.5).abs() < 1e-12);
        assert!(both.inertia_kg_m2[(2, 2)].abs() < 1e-12);
        let with_hand = PandaDynamics::with_payload(&hand());
        assert!((with_hand.links()[6].mass_kg - (0.735522 + 0.7)).abs() < 1e-12);
        assert_eq!(
            PandaDynamics::with_payload(&Payload::NONE),
            PandaDynamics::default()
        );
    }
}
