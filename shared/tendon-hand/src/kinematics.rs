//! Joint angles to tendon lengths to servo angles, and back: a linear rolling-contact model.
//!
//! - A tendon crossing a rolling-contact joint changes length by the moment arm times the joint
//!   angle, so `dl_t = sum_j r_tj q_j` (mm; `r` from the hand file's `moment_arms_mm`).
//! - A servo turned by `theta` (rad from its calibrated zero) lets out `s_t theta` of each tendon
//!   it winds (`s_t` the signed spool radius). The servo angle for a set of tendon lengths is the
//!   least-squares one over its tendons, `theta_m = sum s_t dl_t / sum s_t^2`: exact when an
//!   antagonistic pair's lengths agree (equal and opposite moment arms on a spool wound both ways).
//! - Back: each tendon's length from its servo (`dl_t = s_t theta_m`), then the joint angles that
//!   fit all tendon lengths best, `q = pinv(R) dl` (least squares where a joint has more tendons
//!   than it needs: a finger's abduction and MCP share four tendons).
//!
//! The hot-path methods write into the caller's buffers and allocate nothing.

use crate::hand_file::{HandFileError, HandModel};
use nalgebra::DMatrix;
use station_msgs::{HAND_ACTUATED, HAND_ACTUATED_NAMES};

/// Singular values below this fraction of the largest count as zero in the rank checks.
const RANK_TOLERANCE: f64 = 1e-9;

#[derive(Debug, Clone)]
pub struct TendonKinematics {
    /// Per tendon: mm per radian of each joint.
    moment_arms_mm: Vec<[f64; HAND_ACTUATED]>,
    /// Per tendon: its servo and signed spool radius.
    spool: Vec<(usize, f64)>,
    /// Per servo: `sum s_t^2` over its tendons.
    spool_norm_mm2: Vec<f64>,
    /// Per tendon: its column of `pinv(R)` (radians of each joint per mm of that tendon).
    joints_per_tendon: Vec<[f64; HAND_ACTUATED]>,
    /// Per servo: radians of the servo per radian of each joint (the composed forward map).
    servo_per_joint: Vec<[f64; HAND_ACTUATED]>,
}

impl TendonKinematics {
    /// Builds the maps; refuses a muscle group whose tendons do not determine its joints, or
    /// whose servos cannot move its joints independently (errors name the group's field).
    pub fn new(model: &HandModel) -> Result<Self, HandFileError> {
        let n_t = model.tendons.len();
        let n_s = model.servos.len();
        let moment_arms_mm: Vec<_> = model.tendons.iter().map(|t| t.moment_arms_mm).collect();
        let spool: Vec<_> = model
            .tendons
            .iter()
            .map(|t| (t.servo, t.spool_rad_mm))
            .collect();
        let mut spool_norm_mm2 = vec![0.0; n_s];
        for &(s, r) in &spool {
            spool_norm_mm2[s] += r * r;
        }
        let mut servo_per_joint = vec![[0.0; HAND_ACTUATED]; n_s];
        for (t, &(s, r)) in spool.iter().enumerate() {
            for j in 0..HAND_ACTUATED {
                servo_per_joint[s][j] += r * moment_arms_mm[t][j] / spool_norm_mm2[s];
            }
        }
        check_groups(model, &servo_per_joint)?;
        let r = DMatrix::from_fn(n_t, HAND_ACTUATED, |t, j| moment_arms_mm[t][j]);
        // Full column rank was checked per group, so this is (R^T R)^-1 R^T.
        let pinv = r
            .pseudo_inverse(RANK_TOLERANCE)
            .map_err(|e| invalid(model, "muscle_groups", format!("moment arms: {e}")))?;
        let joints_per_tendon = (0..n_t)
            .map(|t| std::array::from_fn(|j| pinv[(j, t)]))
            .collect();
        Ok(Self {
            moment_arms_mm,
            spool,
            spool_norm_mm2,
            joints_per_tendon,
            servo_per_joint,
        })
    }

    pub fn tendons(&self) -> usize {
        self.spool.len()
    }

    pub fn servos(&self) -> usize {
        self.spool_norm_mm2.len()
    }

    /// Tendon length changes (mm, from the zero pose) for joint angles `q_rad`.
    pub fn joints_to_tendons(&self, q_rad: &[f64; HAND_ACTUATED], tendon_mm: &mut [f64]) {
        for (l, arms) in tendon_mm.iter_mut().zip(&self.moment_arms_mm) {
            *l = arms.iter().zip(q_rad).map(|(r, q)| r * q).sum();
        }
    }

    /// Servo angles (rad from each servo's zero) that give these tendon lengths, least squares
    /// per servo over the tendons it winds.
    pub fn tendons_to_servos(&self, tendon_mm: &[f64], servo_rad: &mut [f64]) {
        servo_rad.fill(0.0);
        for (&(s, r), l) in self.spool.iter().zip(tendon_mm) {
            servo_rad[s] += r * l;
        }
        for (theta, norm) in servo_rad.iter_mut().zip(&self.spool_norm_mm2) {
            *theta /= norm;
        }
    }

    /// Tendon lengths the servos' angles let out.
    pub fn servos_to_tendons(&self, servo_rad: &[f64], tendon_mm: &mut [f64]) {
        for (l, &(s, r)) in tendon_mm.iter_mut().zip(&self.spool) {
            *l = r * servo_rad[s];
        }
    }

    /// The joint angles that fit the tendon lengths best (least squares).
    pub fn tendons_to_joints(&self, tendon_mm: &[f64]) -> [f64; HAND_ACTUATED] {
        let mut q = [0.0; HAND_ACTUATED];
        for (l, column) in tendon_mm.iter().zip(&self.joints_per_tendon) {
            for j in 0..HAND_ACTUATED {
                q[j] += l * column[j];
            }
        }
        q
    }

    /// Radians of servo `s` per radian of each joint.
    pub fn servo_per_joint(&self, s: usize) -> &[f64; HAND_ACTUATED] {
        &self.servo_per_joint[s]
    }

    /// Per servo, the largest output torque that keeps every joint within `joint_limit_nm`
    /// whatever the servos do together: joint torques are `tau_q = M^T tau_s` (virtual work over
    /// `theta = M q`), so `|tau_q_j| <= sum_s |M_sj| c_s`; each servo gets the smallest
    /// `limit_j / sum_s |M_sj|` over the joints it moves.
    pub fn servo_torque_limits_nm(&self, joint_limit_nm: &[f64; HAND_ACTUATED]) -> Vec<f64> {
        let mut column_sum = [0.0; HAND_ACTUATED];
        for row in &self.servo_per_joint {
            for j in 0..HAND_ACTUATED {
                column_sum[j] += row[j].abs();
            }
        }
        self.servo_per_joint
            .iter()
            .map(|row| {
                (0..HAND_ACTUATED)
                    .filter(|&j| row[j] != 0.0)
                    .map(|j| joint_limit_nm[j] / column_sum[j])
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    }
}

fn invalid(model: &HandModel, field: &str, message: String) -> HandFileError {
    HandFileError::Invalid {
        file: model.file.clone(),
        field: field.to_string(),
        message,
    }
}

fn rank(m: &DMatrix<f64>) -> usize {
    let sv = m.clone().svd(false, false).singular_values;
    let max = sv.iter().cloned().fold(0.0, f64::max);
    sv.iter()
        .filter(|&&v| v > max * RANK_TOLERANCE && v > 0.0)
        .count()
}

/// Per muscle group: its tendons must determine its joints (`R_g` of full column rank) and its
/// servos must move them independently (`M_g` of full column rank).
fn check_groups(
    model: &HandModel,
    servo_per_joint: &[[f64; HAND_ACTUATED]],
) -> Result<(), HandFileError> {
    let mut groups: Vec<&str> = model.servos.iter().map(|s| s.group.as_str()).collect();
    groups.dedup();
    for group in groups {
        let servos: Vec<usize> = (0..model.servos.len())
            .filter(|&s| model.servos[s].group == group)
            .collect();
        let joints = &model.servos[servos[0]].joints;
        let tendons: Vec<usize> = servos
            .iter()
            .flat_map(|&s| model.servos[s].tendons.iter().copied())
            .collect();
        let names = || {
            joints
                .iter()
                .map(|&j| HAND_ACTUATED_NAMES[j])
                .collect::<Vec<_>>()
                .join(", ")
        };
        let r = DMatrix::from_fn(tendons.len(), joints.len(), |t, j| {
            model.tendons[tendons[t]].moment_arms_mm[joints[j]]
        });
        let found = rank(&r);
        if found < joints.len() {
            return Err(invalid(
                model,
                &format!("muscle_groups.{group}.moment_arms_mm"),
                format!(
                    "the tendons' lengths do not determine the joints ({}): rank {found} of {}",
                    names(),
                    joints.len()
                ),
            ));
        }
        let m = DMatrix::from_fn(servos.len(), joints.len(), |s, j| {
            servo_per_joint[servos[s]][joints[j]]
        });
        let found = rank(&m);
        if found < joints.len() {
            return Err(invalid(
                model,
                &format!("muscle_groups.{group}.motor_map"),
                format!(
                    "its {} servos cannot move its joints ({}) independently: rank {found} of {}",
                    servos.len(),
                    names(),
                    joints.len()
                ),
            ));
        }
    }
    Ok(())
}
