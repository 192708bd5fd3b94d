//! The 41 error flags of protocol v5 (`research_interface/robot/error.h`, `enum class Error`).

/// Number of entries in `RobotState::errors` and `RobotState::reflex_reason` in v5.
pub const ROBOT_ERROR_COUNT: usize = 41;

/// Flag names in wire order, as libfranka's `getErrorName` spells them.
pub const ROBOT_ERROR_NAMES: [&str; ROBOT_ERROR_COUNT] = [
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "force_controller_desired_force_tolerance_violation",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame_flag",
    "controller_torque_discontinuity",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_J_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "base_acceleration_initialization_timeout",
    "base_acceleration_invalid_reading",
];

/// One bool per error flag; `errors` are the current ones, `reflex_reason` those that stopped
/// the last motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobotErrors(pub [bool; ROBOT_ERROR_COUNT]);

impl Default for RobotErrors {
    fn default() -> Self {
        Self([false; ROBOT_ERROR_COUNT])
    }
}

impl RobotErrors {
    pub fn any(&self) -> bool {
        self.0.iter().any(|&set| set)
    }

    /// Names of the flags that are set, in wire order.
    pub fn active_names(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.0
            .iter()
            .zip(ROBOT_ERROR_NAMES)
            .filter(|(set, _)| **set)
            .map(|(_, name)| name)
    }

    /// Index of a flag by its libfranka name, e.g. "communication_constraints_violation".
    pub fn index_of(name: &str) -> Option<usize> {
        ROBOT_ERROR_NAMES.iter().position(|&n| n == name)
    }
}
