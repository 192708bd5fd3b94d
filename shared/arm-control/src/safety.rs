//! Checks every target passes before the law sees it.
//!
//! Invariants (property-tested below): whatever [`TargetGuard::guard`] is given, its output is
//! finite, its position lies in the workspace box, its approach axis in the orientation cone
//! (to within a few microradians while it slides along the cone's edge, see
//! [`TargetGuard::guard`]), it moves at most `max_linear_speed * tick` and
//! `max_angular_speed * tick` from the previous output, and the joint speeds that move needs
//! stay within `max_joint_speed_fraction * DQ_MAX`.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::error::{ConfigError, check_fraction, check_positive};
use crate::joint_limits::commanded_joint_speed_ratio;
use crate::orientation_limit::OrientationCone;
use crate::rotation::slerp_shortest;
use crate::target::is_pose_valid;
use crate::types::Matrix6x7;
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
    /// Where the TCP's approach axis may point.
    pub orientation: OrientationCone,
    pub max_linear_speed_m_per_s: f64,
    pub max_angular_speed_rad_per_s: f64,
    /// The commanded motion may ask each joint for at most this fraction of its `DQ_MAX`
    /// (0.8: the rest is headroom for the law's tracking, below the brake's onset at 0.9).
    pub max_joint_speed_fraction: f64,
    /// The control period the guard is called at. Fixed on purpose: a late tick makes the
    /// commanded target slower, never faster.
    pub tick_period_s: f64,
}

impl Default for TargetGuardConfig {
    fn default() -> Self {
        Self {
            workspace: WorkspaceBox::default(),
            orientation: OrientationCone::default(),
            max_linear_speed_m_per_s: 0.5,
            max_angular_speed_rad_per_s: 1.5,
            max_joint_speed_fraction: 0.8,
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
        check_fraction("max_joint_speed_fraction", self.max_joint_speed_fraction)?;
        check_positive("tick_period_s", self.tick_period_s)
    }
}

/// What the guard had to do, for the service's health report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TargetGuardCounters {
    /// Ticks whose target had a NaN/inf pose or gain or a non-unit quaternion (the previous
    /// target was kept).
    pub rejected_non_finite: u64,
    /// Ticks whose target position lay outside the workspace box.
    pub position_clamped: u64,
    /// Ticks whose target moved faster than the speed limit allows.
    pub speed_limited: u64,
    /// Ticks whose gains were negative or above [`ImpedanceGains::MAX`].
    pub gains_clamped: u64,
    /// Ticks whose target orientation pointed outside the orientation cone.
    pub orientation_clamped: u64,
    /// Ticks whose step was slowed (or, with a non-finite Jacobian, held) so that the joint
    /// speeds it needs stay within the limit.
    pub joint_speed_limited: u64,
}

/// Sanitises the setpoint stream: NaN rejection, workspace box, orientation cone, Cartesian
/// and joint speed limits, gain range.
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
        if !start.is_valid() {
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
    /// force bounded by its error clip. An orientation outside the cone is kept: the next ticks
    /// turn it in at the angular speed limit. A non-finite pose is ignored.
    pub fn reset_to(&mut self, ee_in_base: &Isometry3<f64>) {
        if !is_pose_valid(ee_in_base) {
            self.counters.rejected_non_finite += 1;
            return;
        }
        let position = self.config.workspace.clamp(&ee_in_base.translation.vector);
        self.commanded.ee_in_base =
            Isometry3::from_parts(Translation3::from(position), ee_in_base.rotation);
    }

    /// One tick: the target the law may track now. `jacobian_in_base` is the TCP Jacobian at
    /// the measured joints: the step toward the target is slowed so the joint speeds it needs
    /// stay within `max_joint_speed_fraction * DQ_MAX` (a non-finite Jacobian holds the
    /// commanded pose).
    ///
    /// The goal is clamped into the box and the cone, then approached at the speed limits. A
    /// step between two orientations inside the cone can bulge out of it when both lie near
    /// its edge; such a step is pulled back onto the cone, at no more than the angular speed
    /// limit, so the output stays within a few microradians of the cone (the speed limits
    /// hold exactly).
    pub fn guard(
        &mut self,
        raw: &CartesianTarget,
        jacobian_in_base: &Matrix6x7,
    ) -> CartesianTarget {
        if !raw.is_valid() {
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
        let goal_rotation = self.config.orientation.clamp(&raw.ee_in_base.rotation);
        if goal_rotation != raw.ee_in_base.rotation {
            self.counters.orientation_clamped += 1;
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
        let (rotation, rotation_limited) =
            step_toward(&previous.rotation, &goal_rotation, max_step_rad);
        limited |= rotation_limited;
        if limited {
            self.counters.speed_limited += 1;
        }
        let rotation = self.back_into_cone(&previous.rotation, rotation, max_step_rad);
        let (position, rotation) =
            self.within_joint_speed(&previous, position, rotation, jacobian_in_base);

        // The step stays on the segment between two in-box points, so it is in the box; the
        // second clamp only guards against rounding.
        let position = self.config.workspace.clamp(&position);
        self.commanded = CartesianTarget::new(
            Isometry3::from_parts(Translation3::from(position), rotation),
            gains,
        );
        self.commanded
    }

    /// `rotation` if inside the cone; else its clamp onto the cone, approached from
    /// `previous` at no more than `max_step_rad`.
    fn back_into_cone(
        &self,
        previous: &UnitQuaternion<f64>,
        rotation: UnitQuaternion<f64>,
        max_step_rad: f64,
    ) -> UnitQuaternion<f64> {
        let cone = &self.config.orientation;
        if cone.contains(&rotation) {
            return rotation;
        }
        step_toward(previous, &cone.clamp(&rotation), max_step_rad).0
    }

    /// The step from `previous` to (`position`, `rotation`), shortened so its joint speeds
    /// stay within the limit.
    fn within_joint_speed(
        &mut self,
        previous: &Isometry3<f64>,
        position: Vector3<f64>,
        rotation: UnitQuaternion<f64>,
        jacobian_in_base: &Matrix6x7,
    ) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let twist = step_twist(previous, &position, &rotation, self.config.tick_period_s);
        let ratio = commanded_joint_speed_ratio(
            jacobian_in_base,
            &twist,
            self.config.max_joint_speed_fraction,
        );
        match ratio {
            Some(r) if r <= 1.0 => (position, rotation),
            Some(r) => {
                // The joint speeds are linear in the twist: a step 1/r as long needs 1/r of
                // them. Both parts shrink alike, so the path does not bend.
                self.counters.joint_speed_limited += 1;
                let fraction = 1.0 / r;
                (
                    previous.translation.vector
                        + (position - previous.translation.vector) * fraction,
                    // Scaled as a rotation vector, not slerped: slerp's near-identity
                    // branch (nlerp) would not shorten the angle by exactly `fraction`.
                    UnitQuaternion::from_scaled_axis(
                        (rotation * previous.rotation.inverse()).scaled_axis() * fraction,
                    ) * previous.rotation,
                )
            }
            None => {
                self.counters.joint_speed_limited += 1;
                (previous.translation.vector, previous.rotation)
            }
        }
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

/// The TCP twist (linear m/s, then angular rad/s, base frame) that moves `from` to
/// (`position`, `rotation`) in `dt_s`.
pub(crate) fn step_twist(
    from: &Isometry3<f64>,
    position: &Vector3<f64>,
    rotation: &UnitQuaternion<f64>,
    dt_s: f64,
) -> Vector6<f64> {
    let linear = (position - from.translation.vector) / dt_s;
    let angular = (rotation * from.rotation.inverse()).scaled_axis() / dt_s;
    Vector6::new(
        linear.x, linear.y, linear.z, angular.x, angular.y, angular.z,
    )
}

/// `to` if within `max_step_rad` of `from`, else the point that far along the shorter arc;
/// and whether it was limited.
fn step_toward(
    from: &UnitQuaternion<f64>,
    to: &UnitQuaternion<f64>,
    max_step_rad: f64,
) -> (UnitQuaternion<f64>, bool) {
    let angle_rad = from.angle_to(to);
    if angle_rad > max_step_rad {
        (slerp_shortest(from, to, max_step_rad / angle_rad), true)
    } else {
        (*to, false)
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

    /// The TCP Jacobian at the Panda's ready pose (forearm down, flange pointing down).
    fn ready_jacobian() -> Matrix6x7 {
        let q = crate::Vector7::from([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]);
        crate::PandaKinematics::default().tcp_jacobian_in_base(&q)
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
        assert_eq!(guard.guard(&bad, &ready_jacobian()).ee_in_base, start);
        bad.ee_in_base = pose(0.4, 0.0, 0.4);
        bad.gains.rotational_damping = f64::INFINITY;
        assert_eq!(guard.guard(&bad, &ready_jacobian()).ee_in_base, start);
        assert_eq!(guard.counters().rejected_non_finite, 2);
    }

    #[test]
    fn far_target_is_clamped_into_the_box() {
        let mut guard = guard_at(pose(0.4, 0.0, 0.4));
        let far = CartesianTarget::new(pose(5.0, -3.0, -2.0), ImpedanceGains::DEFAULT);
        let jacobian = ready_jacobian();
        let mut out = guard.guard(&far, &jacobian);
        for _ in 0..20_000 {
            out = guard.guard(&far, &jacobian);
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
            guard.guard(&goal, &ready_jacobian());
        }
        assert!((guard.commanded().ee_in_base.translation.x - 0.5).abs() < 1e-9);
        for _ in 0..1000 {
            guard.guard(&goal, &ready_jacobian());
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
            guard.guard(&goal, &ready_jacobian());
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
        let out = guard.guard(
            &CartesianTarget::new(pose(0.4, 0.0, 0.4), gains),
            &ready_jacobian(),
        );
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

    /// The cone holds to within a few microradians (see [`TargetGuard::guard`]).
    fn assert_in_cone(config: &TargetGuardConfig, out: &CartesianTarget, tick: usize) {
        let cone = &config.orientation;
        let angle = cone.angle_rad(&out.ee_in_base.rotation);
        assert!(
            angle <= cone.max_angle_rad() + 1e-5,
            "tick {tick}: approach axis {angle} rad from the cone's centre"
        );
    }

    fn assert_joint_speed(
        config: &TargetGuardConfig,
        previous: &CartesianTarget,
        out: &CartesianTarget,
        jacobian: &Matrix6x7,
        tick: usize,
    ) {
        let twist = step_twist(
            &previous.ee_in_base,
            &out.ee_in_base.translation.vector,
            &out.ee_in_base.rotation,
            config.tick_period_s,
        );
        let ratio = commanded_joint_speed_ratio(jacobian, &twist, config.max_joint_speed_fraction)
            .expect("a finite step");
        assert!(
            ratio <= 1.0 + 1e-9,
            "tick {tick}: joint speed ratio {ratio}"
        );
    }

    #[test]
    fn orientation_is_kept_in_the_cone_and_turned_in_from_outside() {
        let config = TargetGuardConfig::default();
        let cone = config.orientation;
        let start = pose(0.4, 0.0, 0.4);
        let mut guard = guard_at(start);
        // Asked to point straight up: it turns at the angular speed limit, stops on the cone.
        let up = CartesianTarget::new(
            Isometry3::from_parts(start.translation, UnitQuaternion::identity()),
            ImpedanceGains::DEFAULT,
        );
        let jacobian = ready_jacobian();
        for _ in 0..3000 {
            guard.guard(&up, &jacobian);
        }
        let angle = cone.angle_rad(&guard.commanded().ee_in_base.rotation);
        assert!((angle - cone.max_angle_rad()).abs() < 1e-9, "{angle}");
        assert!(guard.counters().orientation_clamped > 0);
        // Taken over pointing up: the first ticks turn it in, no faster than the limit.
        guard.reset_to(&up.ee_in_base);
        let max_step_rad = config.max_angular_speed_rad_per_s * config.tick_period_s;
        let mut previous = up.ee_in_base.rotation;
        for _ in 0..1000 {
            let out = guard.guard(&up, &jacobian).ee_in_base.rotation;
            assert!(out.angle_to(&previous) <= max_step_rad + 1e-9);
            assert!(cone.angle_rad(&out) <= cone.angle_rad(&previous) + 1e-12);
            previous = out;
        }
        assert!(cone.contains(&previous));
    }

    #[test]
    fn a_step_the_joints_cannot_follow_is_slowed_and_a_broken_jacobian_holds() {
        // Elbow nearly straight: moving the TCP along the arm needs fast joints.
        let q = crate::Vector7::from([0.0, 0.3, 0.0, -0.1, 0.0, 0.5, 0.785]);
        let kinematics = crate::PandaKinematics::default();
        let (start, jacobian) = kinematics.tcp_pose_and_jacobian(&q);
        let config = TargetGuardConfig {
            workspace: WorkspaceBox::new(Vector3::repeat(-2.0), Vector3::repeat(2.0)).unwrap(),
            ..TargetGuardConfig::default()
        };
        let mut guard = TargetGuard::new(
            config,
            &CartesianTarget::new(start, ImpedanceGains::DEFAULT),
        )
        .unwrap();
        let mut previous = *guard.commanded();
        let outward = start.translation.vector.normalize() * 0.3;
        let goal = CartesianTarget::new(
            Isometry3::from_parts(
                Translation3::from(start.translation.vector + outward),
                start.rotation,
            ),
            ImpedanceGains::DEFAULT,
        );
        for tick in 0..50 {
            let out = guard.guard(&goal, &jacobian);
            assert_joint_speed(&config, &previous, &out, &jacobian, tick);
            previous = out;
        }
        assert!(guard.counters().joint_speed_limited > 0);
        let moved = (previous.ee_in_base.translation.vector - start.translation.vector).norm();
        let max_step_m = config.max_linear_speed_m_per_s * config.tick_period_s;
        assert!(moved > 0.0 && moved < 50.0 * max_step_m, "{moved} m");
        let mut broken = jacobian;
        broken[(0, 0)] = f64::NAN;
        let held = *guard.commanded();
        assert_eq!(guard.guard(&goal, &broken).ee_in_base, held.ee_in_base);
    }

    #[test]
    fn property_no_input_escapes_the_box_or_the_speed_limit() {
        let mut rng = TestRng::new(0xC0FFEE);
        let config = TargetGuardConfig::default();
        let max_step_m = config.max_linear_speed_m_per_s * config.tick_period_s;
        let max_step_rad = config.max_angular_speed_rad_per_s * config.tick_period_s;
        let mut guard = guard_at(pose(0.4, 0.0, 0.4));
        let mut previous = *guard.commanded();
        let jacobian = ready_jacobian();
        // After a take-over outside the cone the output turns in at the angular speed limit.
        let mut outside_cone_until = 0;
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
            if tick % 5_000 == 2_500 {
                // And from an orientation outside the cone (straight up).
                guard.reset_to(&Isometry3::from_parts(
                    previous.ee_in_base.translation,
                    UnitQuaternion::identity(),
                ));
                previous = *guard.commanded();
                outside_cone_until = tick + 2_500;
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
            let out = guard.guard(&raw, &jacobian);
            let p = out.ee_in_base.translation.vector;
            assert!(out.is_valid(), "tick {tick}");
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
            if tick >= outside_cone_until {
                assert_in_cone(&config, &out, tick);
            }
            assert_joint_speed(&config, &previous, &out, &jacobian, tick);
            let mut gains = out.gains;
            assert!(
                !gains.clamp_to_valid_range(),
                "gains out of range at tick {tick}"
            );
            previous = out;
        }
        assert!(guard.counters().rejected_non_finite > 0);
    }
}
