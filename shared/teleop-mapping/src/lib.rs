//! From what an operator does to where the end effector should be (DESIGN 1 and 5: a SpaceMouse
//! for the wrist, or a tracked wrist):
//!
//! - [`WristMapping`]: a tracked wrist pose (Vision Pro, a glove's wrist) to a target. The clutch
//!   anchors the operator's wrist and the robot's target where they are when it engages, so
//!   engaging never moves the robot; while engaged the target follows the operator's motion
//!   since then, rotated into the robot's base frame by the calibration, its translation scaled;
//!   released, the target stays. Every step is limited in linear and angular speed, so a jump of
//!   the tracker (a dropout, a re-detected hand) becomes a bounded motion.
//! - [`SpaceMouseRate`]: a SpaceMouse's deflection (a rate device) to a velocity of the target:
//!   deadband, full scale, axis mapping into the base frame, the same speed limits.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Speed limits of the target (the executor and the controller limit again; this keeps the
/// operator's intent smooth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedLimit {
    pub linear_m_s: f64,
    pub angular_rad_s: f64,
}

impl SpeedLimit {
    /// Moves `from` toward `to` by at most the limits over `dt_s`.
    pub fn step(&self, from: &Isometry3<f64>, to: &Isometry3<f64>, dt_s: f64) -> Isometry3<f64> {
        let dt = dt_s.max(0.0);
        let d = to.translation.vector - from.translation.vector;
        let max_d = self.linear_m_s * dt;
        let p = if d.norm() > max_d { from.translation.vector + d * (max_d / d.norm()) } else { to.translation.vector };
        let dr = to.rotation * from.rotation.inverse();
        let angle = dr.angle();
        let max_a = self.angular_rad_s * dt;
        let r = if angle > max_a {
            from.rotation.slerp(&to.rotation, max_a / angle)
        } else {
            to.rotation
        };
        Isometry3::from_parts(Translation3::from(p), r)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WristConfig {
    /// The operator's tracking frame in the robot's base frame (rotation only: motions, not
    /// positions, are mapped). Identity when the tracker already reports in base axes.
    pub operator_to_base: UnitQuaternion<f64>,
    /// Robot metres per operator metre.
    pub translation_scale: f64,
    pub limit: SpeedLimit,
}

#[derive(Debug, Clone, Copy)]
struct Anchor {
    operator: Isometry3<f64>,
    target: Isometry3<f64>,
}

#[derive(Debug, Clone)]
pub struct WristMapping {
    config: WristConfig,
    anchor: Option<Anchor>,
    target: Isometry3<f64>,
}

impl WristMapping {
    /// Starts disengaged, holding `robot` (the end effector as it is).
    pub fn new(config: WristConfig, robot: Isometry3<f64>) -> Self {
        Self {
            config,
            anchor: None,
            target: robot,
        }
    }

    pub fn engaged(&self) -> bool {
        self.anchor.is_some()
    }

    pub fn target(&self) -> Isometry3<f64> {
        self.target
    }

    /// Holds `robot` while disengaged (the arm may have been moved by something else).
    pub fn hold_at(&mut self, robot: Isometry3<f64>) {
        if self.anchor.is_none() {
            self.target = robot;
        }
    }

    /// Engages (or re-engages) the clutch: the operator's wrist now goes with the target now.
    pub fn engage(&mut self, operator: &Isometry3<f64>) {
        self.anchor = Some(Anchor {
            operator: *operator,
            target: self.target,
        });
    }

    /// Releases the clutch: the target stays where it is.
    pub fn release(&mut self) {
        self.anchor = None;
    }

    /// Where the operator's wrist, `dt_s` after the previous sample, asks the target to be.
    pub fn update(&mut self, operator: &Isometry3<f64>, dt_s: f64) -> Isometry3<f64> {
        let Some(a) = self.anchor else {
            return self.target;
        };
        // A tracker that lost the hand can report garbage: hold, never follow it.
        if !is_finite(operator) {
            return self.target;
        }
        let c = &self.config;
        let r = c.operator_to_base;
        // The operator's motion since engaging, in the base frame.
        let dp = r * (operator.translation.vector - a.operator.translation.vector) * c.translation_scale;
        let dr = r * (operator.rotation * a.operator.rotation.inverse()) * r.inverse();
        let wanted = Isometry3::from_parts(
            Translation3::from(a.target.translation.vector + dp),
            dr * a.target.rotation,
        );
        self.target = c.limit.step(&self.target, &wanted, dt_s);
        self.target
    }
}

fn is_finite(p: &Isometry3<f64>) -> bool {
    p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|x| x.is_finite())
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpaceMouseConfig {
    /// Raw units below which an axis reads zero (the cap rests off-centre).
    pub deadband: i32,
    /// Raw units at full deflection (about 350 on most devices).
    pub full_scale: f64,
    /// The device's translation and rotation axes in the base frame (signs and permutation).
    pub device_to_base: Matrix3<f64>,
    /// Velocity at full deflection, and the limit.
    pub limit: SpeedLimit,
}

/// A SpaceMouse as a rate device for the target.
#[derive(Debug, Clone)]
pub struct SpaceMouseRate {
    config: SpaceMouseConfig,
    target: Isometry3<f64>,
}

impl SpaceMouseRate {
    pub fn new(config: SpaceMouseConfig, robot: Isometry3<f64>) -> Self {
        Self { config, target: robot }
    }

    pub fn target(&self) -> Isometry3<f64> {
        self.target
    }

    /// Holds `robot` (clutch released: the next motion starts from where the arm is).
    pub fn hold_at(&mut self, robot: Isometry3<f64>) {
        self.target = robot;
    }

    fn axis(&self, raw: i32) -> f64 {
        let c = &self.config;
        let mag = raw.unsigned_abs() as f64 - c.deadband.max(0) as f64;
        if mag <= 0.0 {
            return 0.0;
        }
        // Rescaled so the deadband's edge is zero speed and full scale is full speed.
        let span = (c.full_scale - c.deadband.max(0) as f64).max(1.0);
        (mag / span).min(1.0) * raw.signum() as f64
    }

    /// Linear (m/s) and angular (rad/s) velocity in the base frame for a deflection.
    pub fn velocity(&self, translation: [i32; 3], rotation: [i32; 3]) -> (Vector3<f64>, Vector3<f64>) {
        let c = &self.config;
        let t = Vector3::new(self.axis(translation[0]), self.axis(translation[1]), self.axis(translation[2]));
        let r = Vector3::new(self.axis(rotation[0]), self.axis(rotation[1]), self.axis(rotation[2]));
        let mut v = c.device_to_base * t * c.limit.linear_m_s;
        let mut w = c.device_to_base * r * c.limit.angular_rad_s;
        // Diagonal pushes are not faster than straight ones.
        if v.norm() > c.limit.linear_m_s {
            v *= c.limit.linear_m_s / v.norm();
        }
        if w.norm() > c.limit.angular_rad_s {
            w *= c.limit.angular_rad_s / w.norm();
        }
        (v, w)
    }

    /// Integrates a held deflection over `dt_s`.
    pub fn step(&mut self, translation: [i32; 3], rotation: [i32; 3], dt_s: f64) -> Isometry3<f64> {
        let dt = dt_s.max(0.0);
        let (v, w) = self.velocity(translation, rotation);
        let p = self.target.translation.vector + v * dt;
        let r = UnitQuaternion::from_rotation_matrix(&Rotation3::new(w * dt)) * self.target.rotation;
        self.target = Isometry3::from_parts(Translation3::from(p), r);
        self.target
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limit() -> SpeedLimit {
        SpeedLimit {
            linear_m_s: 0.2,
            angular_rad_s: 1.0,
        }
    }

    fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    fn wrist(scale: f64, operator_to_base: UnitQuaternion<f64>) -> WristMapping {
        WristMapping::new(
            WristConfig {
                operator_to_base,
                translation_scale: scale,
                limit: limit(),
            },
            pose(0.5, 0.0, 0.3, 0.0),
        )
    }

    #[test]
    fn engaging_and_releasing_never_move_the_target() {
        let mut m = wrist(1.0, UnitQuaternion::identity());
        let robot = m.target();
        // The operator stands anywhere, turned anyhow: engaging keeps the robot where it is.
        let op = pose(-3.0, 7.0, 1.2, 2.0);
        m.engage(&op);
        let t = m.update(&op, 0.01);
        assert!((t.translation.vector - robot.translation.vector).norm() < 1e-12);
        assert!(t.rotation.angle_to(&robot.rotation) < 1e-12);
        // Moved while engaged, then released and moved on: the target stays.
        for i in 1..=100 {
            m.update(&pose(-3.0 + 0.001 * i as f64, 7.0, 1.2, 2.0), 0.01);
        }
        let moved = m.target();
        m.release();
        let after = m.update(&pose(5.0, 5.0, 5.0, 0.0), 0.01);
        assert_eq!(after, moved);
        // Re-engaged somewhere else: still no jump.
        m.engage(&pose(5.0, 5.0, 5.0, 0.0));
        let again = m.update(&pose(5.0, 5.0, 5.0, 0.0), 0.01);
        assert!((again.translation.vector - moved.translation.vector).norm() < 1e-12);
    }

    #[test]
    fn motion_while_engaged_is_relative_scaled_and_calibrated() {
        // The tracker's x is the base's y (operator facing the robot's side).
        let cal = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let mut m = wrist(0.5, cal);
        let start = m.target();
        m.engage(&pose(1.0, 1.0, 1.0, 0.0));
        let mut t = start;
        // 10 cm along the tracker's x, slowly (within the speed limit), plus a 0.3 rad yaw.
        for i in 1..=100 {
            let f = i as f64 / 100.0;
            t = m.update(&pose(1.0 + 0.1 * f, 1.0, 1.0, 0.3 * f), 0.02);
        }
        let d = t.translation.vector - start.translation.vector;
        assert!((d - Vector3::new(0.0, 0.05, 0.0)).norm() < 1e-9, "{d}");
        let yaw = (t.rotation * start.rotation.inverse()).euler_angles().2;
        assert!((yaw - 0.3).abs() < 1e-9, "{yaw}");
    }

    #[test]
    fn a_tracker_jump_becomes_a_motion_at_the_speed_limit() {
        let mut m = wrist(1.0, UnitQuaternion::identity());
        let start = m.target();
        m.engage(&pose(0.0, 0.0, 0.0, 0.0));
        // The hand is re-detected 1 m away and turned by 2 rad.
        let t = m.update(&pose(1.0, 0.0, 0.0, 2.0), 0.01);
        let d = (t.translation.vector - start.translation.vector).norm();
        assert!((d - 0.2 * 0.01).abs() < 1e-12, "{d}");
        assert!((t.rotation.angle_to(&start.rotation) - 1.0 * 0.01).abs() < 1e-9);
        // A pose of NaN (the hand left tracking) holds.
        let nan = Isometry3::from_parts(Translation3::new(f64::NAN, 0.0, 0.0), UnitQuaternion::identity());
        assert_eq!(m.update(&nan, 0.01), t);
    }

    fn mouse() -> SpaceMouseRate {
        SpaceMouseRate::new(
            SpaceMouseConfig {
                deadband: 20,
                full_scale: 350.0,
                device_to_base: Matrix3::identity(),
                limit: SpeedLimit {
                    linear_m_s: 0.1,
                    angular_rad_s: 0.5,
                },
            },
            pose(0.5, 0.0, 0.3, 0.0),
        )
    }

    #[test]
    fn a_full_push_along_x_for_one_second_moves_the_configured_speed() {
        let mut m = mouse();
        let start = m.target();
        for _ in 0..100 {
            m.step([350, 0, 0], [0, 0, 0], 0.01);
        }
        let d = m.target().translation.vector - start.translation.vector;
        assert!((d - Vector3::new(0.1, 0.0, 0.0)).norm() < 1e-12, "{d}");
        assert!(m.target().rotation.angle_to(&start.rotation) < 1e-12);
    }

    #[test]
    fn the_deadband_reads_zero_and_the_speed_grows_from_its_edge() {
        let m = mouse();
        assert_eq!(m.velocity([20, -20, 5], [19, 0, -20]), (Vector3::zeros(), Vector3::zeros()));
        let (v, _) = m.velocity([185, 0, 0], [0, 0, 0]);
        assert!((v.x - 0.05).abs() < 1e-12, "half way past the deadband is half speed: {v}");
        // Beyond full scale and diagonally: never above the limit.
        let (v, w) = m.velocity([900, 900, 900], [900, -900, 900]);
        assert!((v.norm() - 0.1).abs() < 1e-12 && (w.norm() - 0.5).abs() < 1e-12);
    }
}
