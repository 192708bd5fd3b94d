//! What the law's torque must respect at each joint, on the output path (the Cartesian target
//! is guarded before the law by [`crate::TargetGuard`]; these act on the torque itself):
//!
//! - [`JointLimitRepulsion`]: a soft barrier inside a margin of each position limit, and inside
//!   that margin no torque of the law's that pushes the joint further out
//!   ([`JointLimitRepulsion::without_outward_torque`]);
//! - [`JointVelocityBrake`]: damping that opposes a joint moving faster than a fraction of
//!   `DQ_MAX`, before the robot's own velocity reflex stops the arm at `DQ_MAX`;
//! - [`commanded_joint_speed_ratio`]: how much of the allowed joint speed a step of the
//!   commanded TCP target would take, so the guard can slow the target down.
//!
//! Everything here is added before the torque-rate limit and the `TAU_MAX` clamp, which
//! therefore still hold. The torque rate limit (1 Nm per tick, the robot's own torque-rate
//! reflex is not much above) is why an outward torque already commanded is not cut at once but
//! decays at the rate limit: inside the margin the outward torque never grows and none is
//! newly asked for.

use nalgebra::{Matrix6, Vector6};

use crate::error::ConfigError;
use crate::limits::{DQ_MAX, Q_MAX, Q_MIN, TAU_MAX};
use crate::types::{Matrix6x7, Vector7};

/// A soft barrier at the joint limits: inside `margin_rad` of a limit, a spring pushes the
/// joint back and a damper resists motion toward the limit, both growing linearly from zero at
/// the margin edge (no step in torque) to their full value at the limit.
///
/// Why a repulsive torque and not scaling the command: near a limit the danger is motion of
/// that one joint, which the task or nullspace torque may be causing; scaling the whole
/// command would weaken tracking everywhere and still not push the joint out. The barrier acts
/// before the torque-rate limit and `TAU_MAX`, so it never breaks those.
///
/// The hard part is [`Self::without_outward_torque`]: inside the same margin the law's own
/// torque (task, nullspace, Coriolis) may not push that joint further out, so only the barrier
/// and the joint's other torques toward the inside remain. A torque-controlled arm cannot be
/// stopped dead at a position: a large external push can still drive a joint to the limit,
/// where the robot's own position reflex takes over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimitRepulsion {
    pub margin_rad: f64,
    /// Spring rate inside the margin, Nm/rad; the torque at the limit is `stiffness * margin`.
    pub stiffness_nm_per_rad: Vector7,
    /// Damping at the limit, Nm s/rad (scaled down linearly toward the margin edge).
    pub damping_nm_s_per_rad: Vector7,
}

impl Default for JointLimitRepulsion {
    fn default() -> Self {
        Self {
            margin_rad: 0.1,
            // 20 Nm at the limit on the big joints, 6 Nm on the wrist (half their TAU_MAX).
            stiffness_nm_per_rad: Vector7::from([200.0, 200.0, 200.0, 200.0, 60.0, 60.0, 60.0]),
            damping_nm_s_per_rad: Vector7::from([20.0, 20.0, 20.0, 20.0, 3.0, 3.0, 3.0]),
        }
    }
}

impl JointLimitRepulsion {
    /// No barrier (for tests that want the bare law).
    pub fn disabled() -> Self {
        Self {
            margin_rad: 0.0,
            stiffness_nm_per_rad: Vector7::zeros(),
            damping_nm_s_per_rad: Vector7::zeros(),
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let finite_non_negative = |x: f64| x.is_finite() && x >= 0.0;
        let all_finite_non_negative = |v: &Vector7| v.iter().all(|x| finite_non_negative(*x));
        if !finite_non_negative(self.margin_rad)
            || !all_finite_non_negative(&self.stiffness_nm_per_rad)
            || !all_finite_non_negative(&self.damping_nm_s_per_rad)
        {
            return Err(ConfigError::NotFinite {
                field: "joint limit repulsion (margin, stiffness, damping >= 0)",
            });
        }
        Ok(())
    }

    pub fn torque(&self, q: &Vector7, dq: &Vector7) -> Vector7 {
        let mut tau = Vector7::zeros();
        if self.margin_rad <= 0.0 {
            return tau;
        }
        for i in 0..7 {
            let k = self.stiffness_nm_per_rad[i];
            let d = self.damping_nm_s_per_rad[i];
            // Depth into the margin, capped at the margin so a joint past its limit (sensor
            // glitch, external push) does not get an unbounded torque.
            let depth_low = (self.margin_rad - (q[i] - Q_MIN[i])).clamp(0.0, self.margin_rad);
            if depth_low > 0.0 {
                let fraction = depth_low / self.margin_rad;
                tau[i] += k * depth_low - d * fraction * dq[i].min(0.0);
            }
            let depth_high = (self.margin_rad - (Q_MAX[i] - q[i])).clamp(0.0, self.margin_rad);
            if depth_high > 0.0 {
                let fraction = depth_high / self.margin_rad;
                tau[i] -= k * depth_high + d * fraction * dq[i].max(0.0);
            }
        }
        tau
    }

    /// `tau` with every component that pushes a joint further out removed, for each joint
    /// inside `margin_rad` of a limit or past it (with a zero margin: at or past the limit).
    /// The barrier's own push back is added after this, so inside the margin the law asks for
    /// no outward torque at all.
    pub fn without_outward_torque(&self, q: &Vector7, tau: &Vector7) -> Vector7 {
        let margin = self.margin_rad.max(0.0);
        Vector7::from_fn(|i, _| {
            let mut t = tau[i];
            if q[i] - Q_MIN[i] <= margin {
                t = t.max(0.0);
            }
            if Q_MAX[i] - q[i] <= margin {
                t = t.min(0.0);
            }
            t
        })
    }
}

/// Damping that opposes a joint moving faster than `onset_fraction * DQ_MAX`, growing linearly
/// with the excess speed (zero at the onset, so no torque step) and capped at `TAU_MAX`.
///
/// Why a brake and not a clamp of the command: the arm is torque controlled, so its speed is
/// not commanded; what the law can do is stop adding energy ([`crate::TargetGuard`] keeps the
/// commanded motion within the limits) and take energy out when the arm is pushed or swings
/// faster anyway. Damping is passive, so it cannot destabilise the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointVelocityBrake {
    /// Braking starts at this fraction of `DQ_MAX` (the robot's reflex stops the arm at 1).
    pub onset_fraction: f64,
    /// Nm per rad/s above the onset.
    pub damping_nm_s_per_rad: Vector7,
}

impl Default for JointVelocityBrake {
    fn default() -> Self {
        Self {
            onset_fraction: 0.9,
            // At DQ_MAX: about 22 Nm on the big joints, 2.6 Nm on the wrist (their TAU_MAX / 4).
            // Against a 1 kHz loop and the links' inertia (0.1 kg m^2 and more) this damping is
            // well inside the stable range of a discrete damper (d dt / I < 2).
            damping_nm_s_per_rad: Vector7::from([100.0, 100.0, 100.0, 100.0, 10.0, 10.0, 10.0]),
        }
    }
}

impl JointVelocityBrake {
    /// No brake (for tests that want the bare law).
    pub fn disabled() -> Self {
        Self {
            onset_fraction: 1.0,
            damping_nm_s_per_rad: Vector7::zeros(),
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let fraction_ok = self.onset_fraction.is_finite()
            && self.onset_fraction > 0.0
            && self.onset_fraction <= 1.0;
        let damping_ok = self
            .damping_nm_s_per_rad
            .iter()
            .all(|d| d.is_finite() && *d >= 0.0);
        if !fraction_ok || !damping_ok {
            return Err(ConfigError::NotFinite {
                field: "joint velocity brake (onset in (0, 1], damping >= 0)",
            });
        }
        Ok(())
    }

    pub fn torque(&self, dq: &Vector7) -> Vector7 {
        Vector7::from_fn(|i, _| {
            let onset = self.onset_fraction * DQ_MAX[i];
            let excess = dq[i].abs() - onset;
            if excess > 0.0 {
                let magnitude = (self.damping_nm_s_per_rad[i] * excess).min(TAU_MAX[i]);
                -magnitude * dq[i].signum()
            } else {
                0.0
            }
        })
    }
}

/// Damping of the least-squares inverse used to turn a TCP twist into joint speeds. Small, so
/// that near a singularity the joint speed a step needs is seen (and the step slowed down);
/// not zero, so that at one the estimate stays finite and the target still moves, at no less
/// than about `2 * damping / |twist|` of its speed.
const JOINT_SPEED_DAMPING: f64 = 0.05;

/// The largest `|dq_i| / (fraction * DQ_MAX_i)` of the joint speeds that move the TCP by
/// `twist` (linear m/s then angular rad/s, base frame) at the configuration whose Jacobian is
/// `jacobian`, by damped least squares. Above 1, the twist is too fast by that factor. `None`
/// when the Jacobian or the twist is not finite.
pub fn commanded_joint_speed_ratio(
    jacobian: &Matrix6x7,
    twist: &Vector6<f64>,
    fraction: f64,
) -> Option<f64> {
    let regularised = jacobian * jacobian.transpose()
        + Matrix6::identity() * (JOINT_SPEED_DAMPING * JOINT_SPEED_DAMPING);
    let dq = jacobian.transpose() * regularised.cholesky()?.solve(twist);
    let ratio = (0..7)
        .map(|i| dq[i].abs() / (fraction * DQ_MAX[i]))
        .fold(0.0, f64::max);
    // fold's max drops NaN: check the speeds themselves.
    (dq.iter().all(|v| v.is_finite()) && ratio.is_finite()).then_some(ratio)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::PandaKinematics;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

    #[test]
    fn repulsion_is_zero_mid_range_and_pushes_away_near_limits() {
        let barrier = JointLimitRepulsion::default();
        let mid = Vector7::from_fn(|i, _| 0.5 * (Q_MIN[i] + Q_MAX[i]));
        assert_eq!(
            barrier.torque(&mid, &Vector7::repeat(1.0)),
            Vector7::zeros()
        );
        let near_low = Vector7::from_fn(|i, _| Q_MIN[i] + 0.05);
        let near_high = Vector7::from_fn(|i, _| Q_MAX[i] - 0.05);
        let still = Vector7::zeros();
        let low = barrier.torque(&near_low, &still);
        let high = barrier.torque(&near_high, &still);
        for i in 0..7 {
            assert!((low[i] - 0.05 * barrier.stiffness_nm_per_rad[i]).abs() < 1e-9);
            assert!((high[i] + 0.05 * barrier.stiffness_nm_per_rad[i]).abs() < 1e-9);
        }
        // Moving toward the limit adds damping; moving away does not.
        let toward = barrier.torque(&near_low, &Vector7::repeat(-1.0));
        let away = barrier.torque(&near_low, &Vector7::repeat(1.0));
        assert!((0..7).all(|i| toward[i] > low[i] && (away[i] - low[i]).abs() < 1e-12));
        // Continuous at the margin edge.
        let edge = Vector7::from_fn(|i, _| Q_MIN[i] + barrier.margin_rad - 1e-9);
        assert!(barrier.torque(&edge, &Vector7::repeat(-1.0)).amax() < 1e-6);
        // Bounded past the limit.
        let past = Vector7::from_fn(|i, _| Q_MIN[i] - 1.0);
        let bounded = barrier.torque(&past, &still);
        assert!((0..7).all(|i| {
            (bounded[i] - barrier.stiffness_nm_per_rad[i] * barrier.margin_rad).abs() < 1e-9
        }));
    }

    #[test]
    fn inside_the_margin_no_outward_torque_is_left() {
        let barrier = JointLimitRepulsion::default();
        let tau = Vector7::from([5.0, -5.0, 5.0, -5.0, 1.0, -1.0, 1.0]);
        let mid = Vector7::from_fn(|i, _| 0.5 * (Q_MIN[i] + Q_MAX[i]));
        assert_eq!(barrier.without_outward_torque(&mid, &tau), tau);
        let near_high = Vector7::from_fn(|i, _| Q_MAX[i] - 0.05);
        let past_low = Vector7::from_fn(|i, _| Q_MIN[i] - 0.2);
        let high = barrier.without_outward_torque(&near_high, &tau);
        let low = barrier.without_outward_torque(&past_low, &tau);
        for i in 0..7 {
            assert_eq!(high[i], tau[i].min(0.0), "joint {i} near its upper limit");
            assert_eq!(low[i], tau[i].max(0.0), "joint {i} past its lower limit");
        }
        // With no margin, only at or past the limit.
        let bare = JointLimitRepulsion::disabled();
        assert_eq!(bare.without_outward_torque(&near_high, &tau), tau);
        let at_high = Vector7::from_fn(|i, _| Q_MAX[i]);
        assert!(bare.without_outward_torque(&at_high, &tau).max() <= 0.0);
    }

    #[test]
    fn the_brake_opposes_only_speed_beyond_its_onset() {
        let brake = JointVelocityBrake::default();
        let onset = Vector7::from_fn(|i, _| brake.onset_fraction * DQ_MAX[i]);
        assert_eq!(brake.torque(&(onset * 0.999)), Vector7::zeros());
        assert_eq!(brake.torque(&(-onset * 0.999)), Vector7::zeros());
        let at_limit = Vector7::from_fn(|i, _| DQ_MAX[i]);
        let forward = brake.torque(&at_limit);
        let backward = brake.torque(&-at_limit);
        for i in 0..7 {
            let expected = brake.damping_nm_s_per_rad[i] * (DQ_MAX[i] - onset[i]);
            assert!((forward[i] + expected).abs() < 1e-9, "joint {i}");
            assert!((backward[i] - expected).abs() < 1e-9, "joint {i}");
        }
        // Bounded for any speed, a glitch included.
        let huge = brake.torque(&Vector7::repeat(1e12));
        assert!((0..7).all(|i| (huge[i] + TAU_MAX[i]).abs() < 1e-9));
        assert_eq!(
            JointVelocityBrake::disabled().torque(&Vector7::repeat(9.0)),
            Vector7::zeros()
        );
    }

    #[test]
    fn joint_speed_ratio_scales_with_the_twist_and_sees_a_too_fast_one() {
        let q = Vector7::from([
            0.0,
            -FRAC_PI_4,
            0.0,
            -3.0 * FRAC_PI_4,
            0.0,
            FRAC_PI_2,
            FRAC_PI_4,
        ]);
        let jacobian = PandaKinematics::default().tcp_jacobian_in_base(&q);
        let slow = Vector6::new(0.1, 0.0, 0.0, 0.0, 0.0, 0.0);
        let r = commanded_joint_speed_ratio(&jacobian, &slow, 1.0).unwrap();
        assert!(r > 0.0 && r < 1.0, "{r}");
        let r10 = commanded_joint_speed_ratio(&jacobian, &(slow * 10.0), 1.0).unwrap();
        assert!((r10 - 10.0 * r).abs() < 1e-9 * r10);
        let spin = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 5.0);
        assert!(commanded_joint_speed_ratio(&jacobian, &spin, 1.0).unwrap() > 1.0);
        let mut broken = jacobian;
        broken[(2, 3)] = f64::NAN;
        assert_eq!(commanded_joint_speed_ratio(&broken, &slow, 1.0), None);
    }
}
