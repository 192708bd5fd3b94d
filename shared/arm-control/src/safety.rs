//! Checks every target passes before the law sees it, and a soft barrier at the joint limits.
//!
//! Invariants (property-tested below): whatever [`TargetGuard::guard`] is given, its output is
//! finite, its position lies in the workspace box, and it moves at most
//! `max_linear_speed * tick` and `max_angular_speed * tick` from the previous output.

use nalgebra::{Isometry3, Translation3, Vector3};

use crate::error::{ConfigError, check_positive};
use crate::limits::{Q_MAX, Q_MIN};
use crate::rotation::slerp_shortest;
use crate::target::is_pose_finite;
use crate::types::Vector7;
use crate::{CartesianTarget, ImpedanceGains};

/// Axis-aligned box (base frame, metres) the commanded TCP position must stay in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceBox {
    min_m: Vector3<f64>,
    max_m: Vector3<f64>,
}

impl WorkspaceBox {
    pub fn new(min_m: Vector3<f64>, max_m: Vector3<f64>) -> Result<Self, ConfigError> {
        for (i, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
            let (lo, hi) = (min_m[i], max_m[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(ConfigError::InvalidWorkspaceBox {
                    axis,
                    min_m: lo,
                    max_m: hi,
                });
            }
        }
        Ok(Self { min_m, max_m })
    }

    pub fn min_m(&self) -> Vector3<f64> {
        self.min_m
    }

    pub fn max_m(&self) -> Vector3<f64> {
        self.max_m
    }

    pub fn contains(&self, position_m: &Vector3<f64>) -> bool {
        (0..3).all(|i| self.min_m[i] <= position_m[i] && position_m[i] <= self.max_m[i])
    }

    /// Nearest point of the box; a non-finite coordinate maps to the box centre on that axis.
    pub fn clamp(&self, position_m: &Vector3<f64>) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            let v = position_m[i];
            if v.is_finite() {
                v.clamp(self.min_m[i], self.max_m[i])
            } else {
                0.5 * (self.min_m[i] + self.max_m[i])
            }
        })
    }
}

impl Default for WorkspaceBox {
    fn default() -> Self {
        Self {
            min_m: Vector3::new(0.2, -0.5, 0.05),
            max_m: Vector3::new(0.8, 0.5, 0.8),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetGuardConfig {
    pub workspace: WorkspaceBox,
    pub max_linear_speed_m_per_s: f64,
    pub max_angular_speed_rad_per_s: f64,
    /// The control period the guard is called at. Fixed on purpose: a late tick makes the
    /// commanded target slower, never faster.
    pub tick_period_s: f64,
}

impl Default for TargetGuardConfig {
    fn default() -> Self {
        Self {
            workspace: WorkspaceBox::default(),
            max_linear_speed_m_per_s: 0.5,
            max_angular_speed_rad_per_s: 1.5,
            tick_period_s: 0.001,
        }
    }
}

impl TargetGuardConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("max_linear_speed_m_per_s", self.max_linear_speed_m_per_s)?;
        check_positive(
            "max_angular_speed_rad_per_s",
            self.max_angular_speed_rad_per_s,
        )?;
        check_positive("tick_period_s", self.tick_period_s)
    }
}

/// What the guard had to do, for the service's health report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TargetGuardCounters {
    /// Ticks whose target had a NaN/inf pose or gain (the previous target was kept).
    pub rejected_non_finite: u64,
    /// Ticks whose target position lay outside the workspace box.
    pub position_clamped: u64,
    /// Ticks whose target moved faster than the speed limit allows.
    pub speed_limited: u64,
    /// Ticks whose gains were negative or above [`ImpedanceGains::MAX`].
    pub gains_clamped: u64,
}

/// Sanitises the setpoint stream: NaN rejection, workspace box, speed limit, gain range.
#[derive(Debug, Clone)]
pub struct TargetGuard {
    config: TargetGuardConfig,
    commanded: CartesianTarget,
    counters: TargetGuardCounters,
}

impl TargetGuard {
    /// Starts commanding `start` (its position clamped into the box, gains into range).
    pub fn new(config: TargetGuardConfig, start: &CartesianTarget) -> Result<Self, ConfigError> {
        config.validate()?;
        if !start.is_finite() {
            return Err(ConfigError::NotFinite {
                field: "guard start target",
            });
        }
        let mut guard = Self {
            config,
            commanded: *start,
            counters: TargetGuardCounters::default(),
        };
        guard.commanded.gains.clamp_to_valid_range();
        guard.reset_to(&start.ee_in_base);
        Ok(guard)
    }

    /// Restarts the speed limiter from `ee_in_base` (e.g. the measured pose on take-over). A
    /// pose outside the box is clamped into it: the arm is then pulled in by the law, with the
    /// force bounded by its error clip. A non-finite pose is ignored.
    pub fn reset_to(&mut self, ee_in_base: &Isometry3<f64>) {
        if !is_pose_finite(ee_in_base) {
            self.counters.rejected_non_finite += 1;
            return;
        }
        let position = self.config.workspace.clamp(&ee_in_base.translation.vector);
        self.commanded.ee_in_base =
            Isometry3::from_parts(Translation3::from(position), ee_in_base.rotation);
    }

    /// One tick: the target the law may track now.
    pub fn guard(&mut self, raw: &CartesianTarget) -> CartesianTarget {
        if !raw.is_finite() {
            self.counters.rejected_non_finite += 1;
            return self.commanded;
        }

        let mut gains: ImpedanceGains = raw.gains;
        if gains.clamp_to_valid_range() {
            self.counters.gains_clamped += 1;
        }

        let raw_position = raw.ee_in_base.translation.vector;
        let goal_position = self.config.workspace.clamp(&raw_position);
        if goal_position != raw_position {
            self.counters.position_clamped += 1;
        }

        let previous = self.commanded.ee_in_base;
        let max_step_m = self.config.max_linear_speed_m_per_s * self.config.tick_period_s;
        let step = goal_position - previous.translation.vector;
        let step_m = step.norm();
        let mut limited = false;
        let position = if step_m > max_step_m {
            limited = true;
            previous.translation.vector + step * (max_step_m / step_m)
        } else {
            goal_position
        };

        let max_step_rad = self.config.max_angular_speed_rad_per_s * self.config.tick_period_s;
        let angle_rad = previous.rotation.angle_to(&raw.ee_in_base.rotation);
        let rotation = if angle_rad > max_step_rad {
            limited = true;
            slerp_shortest(
                &previous.rotation,
                &raw.ee_in_base.rotation,
                max_step_rad / angle_rad,
            )
        } else {
            raw.ee_in_base.rotation
        };
        if limited {
            self.counters.speed_limited += 1;
        }

        // The step stays on the segment between two in-box points, so it is in the box; the
        // second clamp only guards against rounding.
        let position = self.config.workspace.clamp(&position);
        self.commanded = CartesianTarget::new(
            Isometry3::from_parts(Translation3::from(position), rotation),
            gains,
        );
        self.commanded
    }

    pub fn commanded(&self) -> &CartesianTarget {
        &self.commanded
    }

    pub fn counters(&self) -> TargetGuardCounters {
        self.counters
    }

    pub fn config(&self) -> &TargetGuardConfig {
        &self.config
    }
}

/// A soft barrier at the joint limits: inside `margin_rad` of a limit, a spring pushes the
/// joint back and a damper resists motion toward the limit, both growing linearly from zero at
/// the margin edge (no step in torque) to their full value at the limit.
///
/// Why a repulsive torque and not scaling the command: near a limit the danger is motion of
/// that one joint, which the task or nullspace torque may be causing; scaling the whole
/// command would weaken tracking everywhere and still not push the joint out. The barrier acts
/// before the torque-rate limit and `TAU_MAX`, so it never breaks those. It is not a hard stop:
/// a large external push can still drive a joint to the limit, where the robot's own limit
/// reflex takes over.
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::TestRng;
    use nalgebra::{Quaternion, UnitQuaternion};

    fn pose(x: f64, y: f64, z: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        )
    }

    fn guard_at(p: Isometry3<f64>) -> TargetGuard {
        TargetGuard::new(
            TargetGuardConfig::default(),
            &CartesianTarget::new(p, ImpedanceGains::DEFAULT),
        )
        .expect("default config is valid")
    }

    #[test]
    fn nan_target_is_rejected_and_counted() {
        let start = pose(0.4, 0.0, 0.4);
        let mut guard = guard_at(start);
        let mut bad = CartesianTarget::new(pose(f64::NAN, 0.0, 0.4), ImpedanceGains::DEFAULT);
        assert_eq!(guard.guard(&bad).ee_in_base, start);
        bad.ee_in_base = pose(0.4, 0.0, 0.4);
        bad.gains.rotational_damping = f64::INFINITY;
        assert_eq!(guard.guard(&bad).ee_in_base, start);
        assert_eq!(guard.counters().rejected_non_finite, 2);
    }

    #[test]
    fn far_target_is_clamped_into_the_box() {
        let mut guard = guard_at(pose(0.4, 0.0, 0.4));
        let far = CartesianTarget::new(pose(5.0, -3.0, -2.0), ImpedanceGains::DEFAULT);
        let mut out = guard.guard(&far);
        for _ in 0..20_000 {
            out = guard.guard(&far);
            assert!(
                guard
                    .config()
                    .workspace
                    .contains(&out.ee_in_base.translation.vector)
            );
        }
        assert!((out.ee_in_base.translation.vector - Vector3::new(0.8, -0.5, 0.05)).norm() < 1e-12);
        assert!(guard.counters().position_clamped > 0);
    }

    #[test]
    fn a_one_metre_jump_is_spread_over_two_seconds() {
        let mut guard = TargetGuard::new(
            TargetGuardConfig {
                workspace: WorkspaceBox::new(
                    Vector3::new(-2.0, -2.0, -2.0),
                    Vector3::new(2.0, 2.0, 2.0),
                )
                .unwrap(),
                ..TargetGuardConfig::default()
            },
            &CartesianTarget::new(pose(0.0, 0.0, 0.4), ImpedanceGains::DEFAULT),
        )
        .unwrap();
        let goal = CartesianTarget::new(pose(1.0, 0.0, 0.4), ImpedanceGains::DEFAULT);
        for _ in 0..1000 {
            guard.guard(&goal);
        }
        assert!((guard.commanded().ee_in_base.translation.x - 0.5).abs() < 1e-9);
        for _ in 0..1000 {
            guard.guard(&goal);
        }
        assert!((guard.commanded().ee_in_base.translation.x - 1.0).abs() < 1e-9);
    }

    #[test]
    fn rotation_speed_is_limited() {
        let start = pose(0.4, 0.0, 0.4);
        let mut guard = guard_at(start);
        let turned = Isometry3::from_parts(
            start.translation,
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.5) * start.rotation,
        );
        let goal = CartesianTarget::new(turned, ImpedanceGains::DEFAULT);
        for _ in 0..500 {
            guard.guard(&goal);
        }
        let angle = guard
            .commanded()
            .ee_in_base
            .rotation
            .angle_to(&start.rotation);
        assert!((angle - 0.75).abs() < 1e-6, "{angle}");
    }

    #[test]
    fn gains_out_of_range_are_clamped() {
        let mut guard = guard_at(pose(0.4, 0.0, 0.4));
        let mut gains = ImpedanceGains::DEFAULT;
        gains.translational_stiffness = 1e9;
        gains.nullspace_stiffness = -3.0;
        let out = guard.guard(&CartesianTarget::new(pose(0.4, 0.0, 0.4), gains));
        assert_eq!(
            out.gains.translational_stiffness,
            ImpedanceGains::MAX.translational_stiffness
        );
        assert_eq!(out.gains.nullspace_stiffness, 0.0);
        assert_eq!(guard.counters().gains_clamped, 1);
    }

    #[test]
    fn bad_configs_are_refused() {
        assert!(
            WorkspaceBox::new(Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 1.0)).is_err()
        );
        let config = TargetGuardConfig {
            max_linear_speed_m_per_s: f64::NAN,
            ..Default::default()
        };
        assert!(
            TargetGuard::new(
                config,
                &CartesianTarget::new(pose(0.4, 0.0, 0.4), ImpedanceGains::DEFAULT)
            )
            .is_err()
        );
    }

    #[test]
    fn property_no_input_escapes_the_box_or_the_speed_limit() {
        let mut rng = TestRng::new(0xC0FFEE);
        let config = TargetGuardConfig::default();
        let max_step_m = config.max_linear_speed_m_per_s * config.tick_period_s;
        let max_step_rad = config.max_angular_speed_rad_per_s * config.tick_period_s;
        let mut guard = guard_at(pose(0.4, 0.0, 0.4));
        let mut previous = *guard.commanded();
        for tick in 0..200_000 {
            if tick % 5_000 == 0 {
                // Occasional take-over from an arbitrary (possibly outside) measured pose.
                guard.reset_to(&pose(
                    rng.uniform(-2.0, 2.0),
                    rng.uniform(-2.0, 2.0),
                    rng.uniform(-2.0, 2.0),
                ));
                previous = *guard.commanded();
            }
            let quaternion = Quaternion::new(
                rng.hostile(1.0),
                rng.hostile(1.0),
                rng.hostile(1.0),
                rng.hostile(1.0),
            );
            let raw = CartesianTarget::new(
                Isometry3::from_parts(
                    Translation3::new(rng.hostile(2.0), rng.hostile(2.0), rng.hostile(2.0)),
                    UnitQuaternion::new_normalize(quaternion),
                ),
                ImpedanceGains {
                    translational_stiffness: rng.hostile(8000.0),
                    translational_damping: rng.hostile(500.0),
                    rotational_stiffness: rng.hostile(400.0),
                    rotational_damping: rng.hostile(40.0),
                    nullspace_stiffness: rng.hostile(200.0),
                },
            );
            let out = guard.guard(&raw);
            let p = out.ee_in_base.translation.vector;
            assert!(out.is_finite(), "tick {tick}");
            assert!(config.workspace.contains(&p), "tick {tick}: {p}");
            assert!(
                (p - previous.ee_in_base.translation.vector).norm() <= max_step_m + 1e-12,
                "tick {tick}"
            );
            assert!(
                out.ee_in_base
                    .rotation
                    .angle_to(&previous.ee_in_base.rotation)
                    <= max_step_rad + 1e-9
            );
            assert!((out.ee_in_base.rotation.norm() - 1.0).abs() < 1e-9);
            let mut gains = out.gains;
            assert!(
                !gains.clamp_to_valid_range(),
                "gains out of range at tick {tick}"
            );
            previous = out;
        }
        assert!(guard.counters().rejected_non_finite > 0);
    }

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
}
