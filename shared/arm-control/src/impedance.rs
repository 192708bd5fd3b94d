//! The Cartesian impedance law of SERL's `cartesian_impedance_controller.cpp`, per 1 ms tick:
//!
//! `tau = no_outward(task + nullspace + coriolis + brake) + barrier` with
//! `task = J^T (-K e - D J dq)`, `nullspace = N (k_ns (q_ns - q) - 2 sqrt(k_ns) dq)`,
//! `N = I - J^T pinv(J^T)` with SERL's damped pseudo-inverse (lambda 0.2) and `e` the clipped
//! pose error; then the change from the previous commanded torque is limited to
//! 1 Nm per tick and the result clamped to `TAU_MAX`. `brake` opposes joint speed near
//! `DQ_MAX`, `barrier` pushes back near a position limit and `no_outward` drops what would push
//! a joint further out there (all three in [`crate::joint_limits`]; not in SERL, which relies on
//! the robot's reflexes). Target pose and gains are low-pass filtered after the torque is
//! computed, as SERL does, so the first tick after [`ImpedanceController::reset_to`] sees zero
//! error.
//!
//! Left out of SERL on purpose: the integral term (its default gain is 0) and the extra joint-1
//! nullspace stiffness (SERL multiplies joint 1's nullspace spring by a second gain, default
//! 100; docs/architecture.md section 6 asks for the plain 0.2 on every joint).

use nalgebra::{Isometry3, Matrix6, Vector3, Vector6};

use crate::error::{ConfigError, check_fraction, check_positive};
use crate::gains::ImpedanceGains;
use crate::joint_limits::{JointLimitRepulsion, JointVelocityBrake};
use crate::kinematics::PandaKinematics;
use crate::limits::TAU_MAX;
use crate::rotation::{orientation_error_in_base, slerp_shortest};
use crate::target::{CartesianTarget, is_pose_valid};
use crate::types::{Matrix6x7, Matrix7, Vector7};

/// What the law needs to know about the arm this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmKinematicState {
    pub q: Vector7,
    pub dq: Vector7,
    /// The TCP in the base frame (from our FK, or Franka's `O_T_EE` if the TCP matches).
    pub ee_in_base: Isometry3<f64>,
    /// Geometric Jacobian of the TCP in the base frame (linear rows first).
    pub jacobian_in_base: Matrix6x7,
    /// Coriolis torque from the robot's model, added as is when present.
    pub coriolis: Option<Vector7>,
}

impl ArmKinematicState {
    /// Pose and Jacobian from our kinematics.
    pub fn from_joints(kinematics: &PandaKinematics, q: &Vector7, dq: &Vector7) -> Self {
        let (ee_in_base, jacobian_in_base) = kinematics.tcp_pose_and_jacobian(q);
        Self {
            q: *q,
            dq: *dq,
            ee_in_base,
            jacobian_in_base,
            coriolis: None,
        }
    }

    pub fn with_coriolis(mut self, coriolis: Option<Vector7>) -> Self {
        self.coriolis = coriolis;
        self
    }

    pub fn is_finite(&self) -> bool {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        finite(self.q.as_slice())
            && finite(self.dq.as_slice())
            && is_pose_valid(&self.ee_in_base)
            && finite(self.jacobian_in_base.as_slice())
            && self.coriolis.is_none_or(|c| finite(c.as_slice()))
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpedanceConfig {
    /// Per-axis clip of the position error, metres (SERL 0.01).
    pub position_error_clip_m: f64,
    /// Per-axis clip of the orientation error vector (SERL 0.05; see
    /// [`orientation_error_in_base`] for its scale).
    pub orientation_error_clip: f64,
    /// Low-pass factor per tick for target pose and gains (SERL 0.005).
    pub filter_factor: f64,
    /// Largest change of commanded torque per tick and joint, Nm (SERL 1.0).
    pub max_torque_step_nm: f64,
    /// Damping of the pseudo-inverse used for the nullspace projector (SERL 0.2).
    pub pseudo_inverse_damping: f64,
    pub joint_limit_repulsion: JointLimitRepulsion,
    pub joint_velocity_brake: JointVelocityBrake,
}

impl Default for ImpedanceConfig {
    fn default() -> Self {
        Self {
            position_error_clip_m: 0.01,
            orientation_error_clip: 0.05,
            filter_factor: 0.005,
            max_torque_step_nm: 1.0,
            pseudo_inverse_damping: 0.2,
            joint_limit_repulsion: JointLimitRepulsion::default(),
            joint_velocity_brake: JointVelocityBrake::default(),
        }
    }
}

impl ImpedanceConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("position_error_clip_m", self.position_error_clip_m)?;
        check_positive("orientation_error_clip", self.orientation_error_clip)?;
        check_fraction("filter_factor", self.filter_factor)?;
        check_positive("max_torque_step_nm", self.max_torque_step_nm)?;
        check_positive("pseudo_inverse_damping", self.pseudo_inverse_damping)?;
        self.joint_limit_repulsion.validate()?;
        self.joint_velocity_brake.validate()
    }
}

/// The law's state: filtered target and gains, nullspace posture, last commanded torque.
#[derive(Debug, Clone)]
pub struct ImpedanceController {
    config: ImpedanceConfig,
    filtered_ee_in_base: Isometry3<f64>,
    filtered_gains: ImpedanceGains,
    nullspace_q: Vector7,
    previous_torque: Vector7,
    non_finite_state_count: u64,
}

impl ImpedanceController {
    /// Starts holding `ee_in_base` with nullspace posture `q` and zero previous torque. Gains
    /// start at `gains` (SERL starts them at zero and lets the filter ramp them up; with the
    /// filtered target equal to the present pose there is nothing to ramp for).
    pub fn new(
        config: ImpedanceConfig,
        q: &Vector7,
        ee_in_base: &Isometry3<f64>,
        gains: ImpedanceGains,
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        if !is_pose_valid(ee_in_base) || !q.iter().all(|v| v.is_finite()) {
            return Err(ConfigError::NotFinite {
                field: "controller start pose / q",
            });
        }
        let mut filtered_gains = gains;
        filtered_gains.clamp_to_valid_range();
        if !filtered_gains.is_finite() {
            return Err(ConfigError::NotFinite {
                field: "controller start gains",
            });
        }
        Ok(Self {
            config,
            filtered_ee_in_base: *ee_in_base,
            filtered_gains,
            nullspace_q: *q,
            previous_torque: Vector7::zeros(),
            non_finite_state_count: 0,
        })
    }

    /// Takes over from a held pose without a jump: filtered target := `ee_in_base`, nullspace
    /// posture := `q`, previous torque := `last_commanded_torque` (sanitised into `TAU_MAX`).
    ///
    /// Pass the torque last *commanded* to the joints without gravity (Franka `tau_J_d`, or
    /// this controller's own last output), not the measured `tau_J`, which includes gravity
    /// on the real robot; pass zeros when nothing was commanded.
    pub fn reset_to(
        &mut self,
        q: &Vector7,
        ee_in_base: &Isometry3<f64>,
        last_commanded_torque: &Vector7,
    ) {
        if is_pose_valid(ee_in_base) {
            self.filtered_ee_in_base = *ee_in_base;
        }
        if q.iter().all(|v| v.is_finite()) {
            self.nullspace_q = *q;
        }
        self.previous_torque = Vector7::from_fn(|i, _| {
            let tau = last_commanded_torque[i];
            if tau.is_finite() {
                tau.clamp(-TAU_MAX[i], TAU_MAX[i])
            } else {
                0.0
            }
        });
    }

    /// One 1 ms tick: the joint torque to command (gravity excluded).
    ///
    /// Whatever the inputs, the result is finite, within `TAU_MAX`, and differs from the
    /// previous result by at most `max_torque_step_nm` per joint. A non-finite state makes
    /// the law aim at zero torque (reached at the rate limit) and is counted.
    pub fn step(&mut self, state: &ArmKinematicState, target: &CartesianTarget) -> [f64; 7] {
        let desired = if state.is_finite() {
            self.law_torque(state)
        } else {
            self.non_finite_state_count += 1;
            Vector7::zeros()
        };
        let torque = self.rate_limited_and_clamped(&desired);
        self.previous_torque = torque;
        if target.is_valid() {
            self.filter_toward(target);
        }
        torque.into()
    }

    /// The law before rate limiting (non-finite entries become 0 later).
    fn law_torque(&self, state: &ArmKinematicState) -> Vector7 {
        let gains = &self.filtered_gains;
        let jacobian = &state.jacobian_in_base;
        let error = clipped_pose_error(
            &state.ee_in_base,
            &self.filtered_ee_in_base,
            self.config.position_error_clip_m,
            self.config.orientation_error_clip,
        );
        let stiffness = Vector6::new(
            gains.translational_stiffness,
            gains.translational_stiffness,
            gains.translational_stiffness,
            gains.rotational_stiffness,
            gains.rotational_stiffness,
            gains.rotational_stiffness,
        );
        let damping = Vector6::new(
            gains.translational_damping,
            gains.translational_damping,
            gains.translational_damping,
            gains.rotational_damping,
            gains.rotational_damping,
            gains.rotational_damping,
        );
        let ee_velocity = jacobian * state.dq;
        let wrench = -stiffness.component_mul(&error) - damping.component_mul(&ee_velocity);
        let task_torque = jacobian.transpose() * wrench;

        let k_ns = gains.nullspace_stiffness;
        let posture_torque = (self.nullspace_q - state.q) * k_ns - state.dq * (2.0 * k_ns.sqrt());
        let nullspace_torque = self.nullspace_projector(jacobian) * posture_torque;

        let coriolis = state.coriolis.unwrap_or_else(Vector7::zeros);
        let brake = self.config.joint_velocity_brake.torque(&state.dq);
        let limits = &self.config.joint_limit_repulsion;
        let inward_only = limits.without_outward_torque(
            &state.q,
            &(task_torque + nullspace_torque + coriolis + brake),
        );
        inward_only + limits.torque(&state.q, &state.dq)
    }

    /// `I - J^T pinv(J^T)` with `pinv(J^T) = (J J^T + lambda^2 I)^-1 J` (SERL's damped SVD
    /// pseudo-inverse written in closed form). Falls back to no projection (zero) if the
    /// factorisation fails, which a finite J with lambda > 0 cannot cause.
    fn nullspace_projector(&self, jacobian: &Matrix6x7) -> Matrix7 {
        let lambda = self.config.pseudo_inverse_damping;
        let regularised = jacobian * jacobian.transpose() + Matrix6::identity() * (lambda * lambda);
        match regularised.cholesky() {
            Some(cholesky) => Matrix7::identity() - jacobian.transpose() * cholesky.solve(jacobian),
            None => Matrix7::zeros(),
        }
    }

    fn rate_limited_and_clamped(&self, desired: &Vector7) -> Vector7 {
        let max_step = self.config.max_torque_step_nm;
        Vector7::from_fn(|i, _| {
            let previous = self.previous_torque[i];
            let wanted = if desired[i].is_finite() {
                desired[i]
            } else {
                0.0
            };
            let limited = previous + (wanted - previous).clamp(-max_step, max_step);
            // previous is within TAU_MAX (reset_to sanitises it), so this clamp never widens
            // the step.
            limited.clamp(-TAU_MAX[i], TAU_MAX[i])
        })
    }

    fn filter_toward(&mut self, target: &CartesianTarget) {
        let factor = self.config.filter_factor;
        let position = self.filtered_ee_in_base.translation.vector;
        let position = position + (target.ee_in_base.translation.vector - position) * factor;
        let rotation = slerp_shortest(
            &self.filtered_ee_in_base.rotation,
            &target.ee_in_base.rotation,
            factor,
        );
        self.filtered_ee_in_base = Isometry3::from_parts(position.into(), rotation);
        self.filtered_gains.filter_toward(&target.gains, factor);
    }

    pub fn set_nullspace_posture(&mut self, q: &Vector7) {
        if q.iter().all(|v| v.is_finite()) {
            self.nullspace_q = *q;
        }
    }

    pub fn filtered_target(&self) -> CartesianTarget {
        CartesianTarget::new(self.filtered_ee_in_base, self.filtered_gains)
    }

    pub fn previous_torque(&self) -> Vector7 {
        self.previous_torque
    }

    /// Ticks whose state had a NaN/inf (and got a decaying torque instead of the law).
    pub fn non_finite_state_count(&self) -> u64 {
        self.non_finite_state_count
    }

    pub fn config(&self) -> &ImpedanceConfig {
        &self.config
    }
}

/// `[position error; orientation error]`, each pointing like `current - desired`, in the base
/// frame, clipped per axis to `+-position_clip_m` and `+-orientation_clip`.
pub fn clipped_pose_error(
    ee_in_base: &Isometry3<f64>,
    desired_ee_in_base: &Isometry3<f64>,
    position_clip_m: f64,
    orientation_clip: f64,
) -> Vector6<f64> {
    let position: Vector3<f64> = (ee_in_base.translation.vector
        - desired_ee_in_base.translation.vector)
        .map(|v| v.clamp(-position_clip_m, position_clip_m));
    let orientation = orientation_error_in_base(&ee_in_base.rotation, &desired_ee_in_base.rotation)
        .map(|v| v.clamp(-orientation_clip, orientation_clip));
    Vector6::new(
        position.x,
        position.y,
        position.z,
        orientation.x,
        orientation.y,
        orientation.z,
    )
}

#[cfg(test)]
mod tests;
