//! The failure states a self-correction episode starts from (the paper's protocol: the operator
//! records the recovery from a staged failure). The sim stages one at reset, on top of the
//! seed's start (the same table, basket and lighting), so the expert, or a person at the
//! station, starts the episode inside the failure and the recording holds only the recovery:
//!
//! - `no_grasp`, a missed grasp: the loaf lies 6-9 cm from where the operator aimed, and the
//!   hand hovers, open again, a few centimetres above that spot;
//! - `unstable_grasp`, the loaf slipped out of the hand on the way: it lies on the table a few
//!   centimetres towards the basket, turned, and the hand is up at carrying height above it.
//!
//! Only the bread scene stages failures so far, and not yet `misalignment` (a loaf left by the
//! basket lies where the expert's grasp does not hold it). The hand starts open in every stage (a tendon
//! hand's closed pose cannot be set without its tendons' equilibrium); the arm is put at the
//! staged pose by inverse kinematics from the seed's start joints, so the controllers start
//! there at rest.

use crate::SceneError;
use crate::instance::{SceneInstance, id};
use crate::model::{ARM_Q_MAX, ARM_Q_MIN, Scene};
use crate::rng::Rng;
use arm_control::{PandaKinematics, Vector7};
use mujoco_rs::prelude::*;
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use station_msgs::{ARM_JOINTS, StagedFailure};

/// The staged draws come from their own stream of the seed: the seed's start is unchanged.
const STAGE_STREAM: u64 = 0x5354_4147;
/// Where the loaf's centre sits along the fingers from the flange in the palm-down grasp.
pub const LOAF_ALONG_FINGERS_M: f64 = 0.045;
/// The flange's height over the table in the palm-down grasp of the loaf.
pub const GRASP_FLANGE_Z_M: f64 = 0.09;
/// The furthest towards the basket a dropped loaf lands (the demonstrations' loaves lie at
/// y -0.18 to -0.02).
const DROP_MAX_Y_M: f64 = -0.01;

/// The palm-down grasp's orientation for a loaf at `yaw`: the palm faces the table (flange
/// y = -z), the fingers (flange z) across the loaf's width.
pub fn palm_down(yaw: f64) -> UnitQuaternion<f64> {
    let zf = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    let yf = Vector3::new(0.0, 0.0, -1.0);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(
        &[yf.cross(&zf), yf, zf],
    )))
}

/// The flange palm-down over a loaf at `xy`, `yaw`, at height `z`.
pub fn flange_over(xy: [f64; 2], yaw: f64, z: f64) -> Isometry3<f64> {
    let zf = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    let p = Vector3::new(xy[0], xy[1], z) - LOAF_ALONG_FINGERS_M * zf;
    Isometry3::from_parts(Translation3::from(p), palm_down(yaw))
}

/// What a stage put where.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Staged {
    pub failure: StagedFailure,
    pub arm_q: [f64; ARM_JOINTS],
    /// The flange at the staged pose.
    pub flange: Isometry3<f64>,
    /// The loaf's centre and yaw before and after the stage.
    pub loaf_before: ([f64; 3], f64),
    pub loaf: ([f64; 3], f64),
}

impl SceneInstance {
    /// Stages `failure` on the scene's start (after [`SceneInstance::new`] or `reset`): moves the
    /// object and puts the arm at rest where the failure left them. `StagedFailure::None` leaves
    /// the start as it is.
    pub fn stage(&mut self, failure: StagedFailure) -> Result<Staged, SceneError> {
        let scene = self.config().scene;
        let err = |message: String| SceneError::Stage {
            scene: scene.name(),
            failure: failure.label(),
            message,
        };
        let arm_adr = self.arm_qpos_adr();
        let arm_q0: [f64; ARM_JOINTS] = std::array::from_fn(|i| self.data().qpos()[arm_adr[i]]);
        let kin = PandaKinematics::default();
        let start_flange = kin.tcp_in_base(&Vector7::from_column_slice(&arm_q0));
        if failure == StagedFailure::None {
            return Ok(Staged {
                failure,
                arm_q: arm_q0,
                flange: start_flange,
                loaf_before: ([0.0; 3], 0.0),
                loaf: ([0.0; 3], 0.0),
            });
        }
        if scene != Scene::Bread {
            return Err(err("only the bread scene stages failures (so far)".into()));
        }
        let j = id(self.model(), scene, MjtObjBase::mjOBJ_JOINT, "bread_free")?;
        let a = self.model().jnt_qposadr()[j] as usize;
        let q = self.data().qpos();
        let loaf_p = [q[a], q[a + 1], q[a + 2]];
        let (w, x, y, z) = (q[a + 3], q[a + 4], q[a + 5], q[a + 6]);
        let loaf_yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));

        let mut rng = Rng::stream(self.config().seed, STAGE_STREAM);
        let ([lx, ly], yaw, flange) = match failure {
            StagedFailure::NoGrasp => {
                // The hand closed on the table beside the loaf and opened again above the spot.
                let dir = 2.0 * std::f64::consts::PI * rng.unit();
                let dist = 0.06 + 0.03 * rng.unit();
                let xy = [
                    (loaf_p[0] + dist * dir.cos()).clamp(0.40, 0.60),
                    (loaf_p[1] + dist * dir.sin()).clamp(-0.20, 0.02),
                ];
                let flange = flange_over(
                    [loaf_p[0], loaf_p[1]],
                    loaf_yaw,
                    GRASP_FLANGE_Z_M + 0.05 + rng.symmetric(0.01),
                );
                (xy, loaf_yaw + rng.symmetric(0.3), flange)
            }
            StagedFailure::UnstableGrasp => {
                // Dropped on the way: a few centimetres towards the basket, turned. Where a loaf
                // is put at y above about 0 the expert's grasp no longer holds it (dry runs), so
                // the drop stays on the start's side of the table.
                let xy = [
                    (loaf_p[0] + rng.symmetric(0.04)).clamp(0.42, 0.58),
                    (loaf_p[1] + 0.03 + 0.04 * rng.unit()).min(DROP_MAX_Y_M),
                ];
                let flange = flange_over(
                    [xy[0] + rng.symmetric(0.02), xy[1] + rng.symmetric(0.02)],
                    loaf_yaw,
                    GRASP_FLANGE_Z_M + 0.18 + rng.symmetric(0.02),
                );
                (xy, loaf_yaw + rng.symmetric(0.3), flange)
            }
            StagedFailure::Misalignment => {
                return Err(err(
                    "a placement that missed leaves the loaf by the basket, where the expert's \
                     grasp does not hold it yet (dry runs: 0 of 6); bread stages no_grasp and \
                     unstable_grasp"
                        .into(),
                ));
            }
            StagedFailure::None => unreachable!("returned above"),
        };
        let arm_q = solve_ik(&kin, &flange, &arm_q0).map_err(err)?;

        let data = self.data_mut();
        let qpos = data.qpos_mut();
        qpos[a] = lx;
        qpos[a + 1] = ly;
        let (c, s) = ((yaw / 2.0).cos(), (yaw / 2.0).sin());
        // The loaf lies flat: a yaw about the world z (the model's loaf is unrotated).
        qpos[a + 3] = c;
        qpos[a + 4] = 0.0;
        qpos[a + 5] = 0.0;
        qpos[a + 6] = s;
        for (i, &adr) in arm_adr.iter().enumerate() {
            qpos[adr] = arm_q[i];
        }
        data.qvel_mut().fill(0.0);
        data.forward();
        Ok(Staged {
            failure,
            arm_q,
            flange,
            loaf_before: (loaf_p, loaf_yaw),
            loaf: ([lx, ly, loaf_p[2]], yaw),
        })
    }
}

/// Joints that put the flange at `target`, by damped least squares from `q0` inside the joint
/// limits (5 cm in from each); the error says how far it got.
fn solve_ik(
    kin: &PandaKinematics,
    target: &Isometry3<f64>,
    q0: &[f64; ARM_JOINTS],
) -> Result<[f64; ARM_JOINTS], String> {
    const DAMPING: f64 = 0.05;
    const MAX_STEP_RAD: f64 = 0.1;
    let mut q = Vector7::from_column_slice(q0);
    let (mut dp, mut dr) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..2000 {
        let (pose, jac) = kin.tcp_pose_and_jacobian(&q);
        let ep = target.translation.vector - pose.translation.vector;
        let er = (target.rotation * pose.rotation.inverse()).scaled_axis();
        (dp, dr) = (ep.norm(), er.norm());
        if dp < 1e-4 && dr < 1e-3 {
            return Ok(std::array::from_fn(|i| q[i]));
        }
        let e = Vector6::new(ep.x, ep.y, ep.z, er.x, er.y, er.z);
        let jjt = jac * jac.transpose() + Matrix6::identity() * DAMPING * DAMPING;
        let Some(inv) = jjt.try_inverse() else { break };
        let mut dq = jac.transpose() * (inv * e);
        let biggest = dq.amax();
        if biggest > MAX_STEP_RAD {
            dq *= MAX_STEP_RAD / biggest;
        }
        q += dq;
        for i in 0..ARM_JOINTS {
            q[i] = q[i].clamp(ARM_Q_MIN[i] + 0.05, ARM_Q_MAX[i] - 0.05);
        }
    }
    Err(format!(
        "no joints reach the staged flange pose {:?} from the start joints (left {:.1} mm, \
         {:.3} rad off)",
        target.translation.vector.as_slice(),
        dp * 1e3,
        dr
    ))
}
