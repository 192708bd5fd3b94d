//! The simulated world: one MuJoCo model and data, stepped at 1 ms, behaving like the arm and
//! hand hardware (torques in, measured state out, a brake reflex when commands stop).
//!
//! Nothing here allocates after [`World::new`]: commands are copied into fixed arrays, states are
//! written into caller-owned messages, and MuJoCo's `mj_step` works inside its preallocated arena.

use crate::SimError;
use crate::model::{self, Scene};
use crate::rng::Rng;
use crate::task::TaskConfig;
use mujoco_rs::prelude::*;
use station_msgs::{
    ARM_JOINTS, ArmHardwareState, ArmTorqueCommand, ControlMode, HAND_ACTUATED, HAND_JOINTS,
    HandActuatorCommand, HandHardwareState, MAX_QPOS, SimWorldState,
};
use std::sync::Arc;

/// Physics step (the model's `timestep`): one hardware tick.
pub const STEP_S: f64 = 0.001;

/// Steps without a fresh command after which a device brakes: 20 ms.
pub const BRAKE_AFTER_STEPS: u64 = 20;

/// The arm's start pose before randomisation (the Franka "ready" pose).
pub const ARM_READY_Q: [f64; ARM_JOINTS] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
/// Half-width of the uniform noise added to each arm joint at reset.
pub const ARM_START_NOISE_RAD: f64 = 0.1;

/// The brake: a stiff joint-space PD to the pose where the device stopped, the robot's own.
const ARM_BRAKE_KP: [f64; ARM_JOINTS] = [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0];
const ARM_BRAKE_KD: [f64; ARM_JOINTS] = [50.0, 50.0, 50.0, 50.0, 20.0, 15.0, 5.0];
const HAND_BRAKE_KP: f64 = 3.0;
const HAND_BRAKE_KD: f64 = 0.03;

/// Panda limits (DESIGN section 5).
pub const ARM_Q_MIN: [f64; ARM_JOINTS] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
pub const ARM_Q_MAX: [f64; ARM_JOINTS] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
pub const ARM_TAU_MAX: [f64; ARM_JOINTS] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];

/// Why a step failed. `Copy` and allocation-free, so the loop can report it without the heap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StepFault {
    /// MuJoCo found a non-finite acceleration (and reset the data): the simulation blew up.
    #[error("simulation unstable at step {step}: bad acceleration (MuJoCo reset the state)")]
    Unstable { step: u64 },
}

/// Why a [`SimWorldState`] cannot pose this world. `Copy` and allocation-free, like [`StepFault`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PoseMismatch {
    #[error("the sim runs scene {theirs:?}, this model is scene {ours:?}")]
    Scene {
        ours: &'static str,
        theirs: station_msgs::FixedStr<32>,
    },
    #[error(
        "scene {scene:?}: the sim's state has nq = {theirs}, this model {ours} (another model version?)"
    )]
    Nq {
        scene: &'static str,
        ours: usize,
        theirs: u32,
    },
    #[error("scene {scene:?}: resetting to the sim's seed failed")]
    Reset { scene: &'static str },
}

/// What the world is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WorldConfig {
    pub scene: Scene,
    pub seed: u64,
}

/// One device's command intake, watchdog and brake (the arm's and the hand's work alike).
#[derive(Debug, Clone)]
struct Device<const N: usize> {
    /// The newest command received and not yet looked at: (seq, state_seq, tau).
    pending: Option<(u64, u64, [f64; N])>,
    tau: [f64; N],
    applied_seq: u64,
    last_command_step: u64,
    braked: bool,
    /// The first state seq that reports the brake; a command computed from an older state does
    /// not release it.
    brake_seq: u64,
    hold: [f64; N],
    rejected: u64,
}

impl<const N: usize> Device<N> {
    fn new(hold: [f64; N]) -> Self {
        // The hardware starts braked at its start pose; the first command releases it.
        Self {
            pending: None,
            tau: [0.0; N],
            applied_seq: 0,
            last_command_step: 0,
            braked: true,
            brake_seq: 0,
            hold,
            rejected: 0,
        }
    }

    fn receive(&mut self, seq: u64, state_seq: u64, tau: &[f64; N]) {
        if tau.iter().all(|t| t.is_finite()) {
            self.pending = Some((seq, state_seq, *tau));
        } else {
            self.rejected += 1;
        }
    }

    /// Takes the pending command and runs the watchdog, before the step that turns state
    /// `step` into `step + 1`.
    fn update(&mut self, step: u64, q: &[f64; N]) {
        if let Some((seq, state_seq, tau)) = self.pending.take()
            && (!self.braked || state_seq >= self.brake_seq)
        {
            self.braked = false;
            self.tau = tau;
            self.applied_seq = seq;
            self.last_command_step = step;
        }
        if !self.braked && step - self.last_command_step >= BRAKE_AFTER_STEPS {
            self.braked = true;
            self.hold = *q;
            self.brake_seq = step + 1;
        }
    }

    fn mode(&self) -> ControlMode {
        if self.braked {
            ControlMode::Braked
        } else {
            ControlMode::Tracking
        }
    }
}

struct HandIndex {
    joint_qadr: [usize; HAND_JOINTS],
    act_qadr: [usize; HAND_ACTUATED],
    act_dadr: [usize; HAND_ACTUATED],
    /// Actuator ids in `HAND_ACTUATED_NAMES` order.
    act: [usize; HAND_ACTUATED],
    touch_adr: [usize; 5],
}

/// The simulated world.
pub struct World {
    config: WorldConfig,
    task: TaskConfig,
    data: MjData<Arc<MjModel>>,
    model: Arc<MjModel>,
    arm_qadr: [usize; ARM_JOINTS],
    arm_dadr: [usize; ARM_JOINTS],
    arm_act: [usize; ARM_JOINTS],
    hand: Option<HandIndex>,
    arm: Device<ARM_JOINTS>,
    hand_dev: Device<HAND_ACTUATED>,
    step: u64,
    bad_qacc_seen: i32,
}

fn id(model: &MjModel, scene: Scene, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    model.name_to_id(kind, name).ok_or_else(|| SimError::Model {
        scene: scene.name(),
        message: format!("no {kind:?} named {name:?}"),
    })
}

impl World {
    /// Builds the world of `config.seed`: its task config, the model that shows it
    /// ([`model::build`]), and the reset start pose.
    pub fn new(config: WorldConfig) -> Result<Self, SimError> {
        let (model, task) = model::build(config.scene, config.seed)?;
        let model = Arc::new(model);
        let scene = config.scene;
        let nq = model.ffi().nq as usize;
        if nq > MAX_QPOS {
            return Err(SimError::Model {
                scene: scene.name(),
                message: format!(
                    "nq = {nq} does not fit SimWorldState (station_msgs::MAX_QPOS = {MAX_QPOS}): \
                     raise MAX_QPOS and bump the message's version"
                ),
            });
        }
        let joint = |name: &str| id(&model, scene, MjtObjBase::mjOBJ_JOINT, name);
        let actuator = |name: &str| id(&model, scene, MjtObjBase::mjOBJ_ACTUATOR, name);
        let qadr = |j: usize| model.jnt_qposadr()[j] as usize;
        let dadr = |j: usize| model.jnt_dofadr()[j] as usize;

        let mut arm_qadr = [0; ARM_JOINTS];
        let mut arm_dadr = [0; ARM_JOINTS];
        let mut arm_act = [0; ARM_JOINTS];
        for i in 0..ARM_JOINTS {
            let j = joint(model::ARM_JOINT_NAMES[i])?;
            arm_qadr[i] = qadr(j);
            arm_dadr[i] = dadr(j);
            arm_act[i] = actuator(model::ARM_ACTUATOR_NAMES[i])?;
        }
        let hand = if scene.has_hand() {
            let mut h = HandIndex {
                joint_qadr: [0; HAND_JOINTS],
                act_qadr: [0; HAND_ACTUATED],
                act_dadr: [0; HAND_ACTUATED],
                act: [0; HAND_ACTUATED],
                touch_adr: [0; 5],
            };
            for (i, name) in model::HAND_JOINT_NAMES.iter().enumerate() {
                h.joint_qadr[i] = qadr(joint(name)?);
            }
            for (i, name) in model::HAND_ACTUATED_NAMES.iter().enumerate() {
                let j = joint(name)?;
                h.act_qadr[i] = qadr(j);
                h.act_dadr[i] = dadr(j);
                h.act[i] = actuator(&format!("{name}_motor"))?;
            }
            for (i, name) in model::FINGERTIP_SENSOR_NAMES.iter().enumerate() {
                let s = id(&model, scene, MjtObjBase::mjOBJ_SENSOR, name)?;
                h.touch_adr[i] = model.sensor_adr()[s] as usize;
            }
            Some(h)
        } else {
            None
        };
        let data = MjData::new(model.clone());
        let mut world = World {
            config,
            task,
            data,
            model,
            arm_qadr,
            arm_dadr,
            arm_act,
            hand,
            arm: Device::new([0.0; ARM_JOINTS]),
            hand_dev: Device::new([0.0; HAND_ACTUATED]),
            step: 0,
            bad_qacc_seen: 0,
        };
        world.reset(config.seed)?;
        Ok(world)
    }

    /// Puts the world back to its start: robot start pose and object poses drawn from `seed`.
    /// Another seed has another task config, so another model: the world is rebuilt (this
    /// allocates; a reset to the same seed does not).
    pub fn reset(&mut self, seed: u64) -> Result<(), SimError> {
        if seed != self.config.seed {
            *self = World::new(WorldConfig {
                scene: self.config.scene,
                seed,
            })?;
            return Ok(());
        }
        self.data.reset();
        let mut rng = Rng::new(seed);
        let mut q0 = [0.0; ARM_JOINTS];
        for i in 0..ARM_JOINTS {
            q0[i] = (ARM_READY_Q[i] + rng.symmetric(ARM_START_NOISE_RAD))
                .clamp(ARM_Q_MIN[i] + 0.05, ARM_Q_MAX[i] - 0.05);
            self.data.qpos_mut()[self.arm_qadr[i]] = q0[i];
        }
        let scene = self.config.scene;
        for name in scene.objects() {
            let j = id(&self.model, scene, MjtObjBase::mjOBJ_JOINT, name)?;
            let a = self.model.jnt_qposadr()[j] as usize;
            let (dx, dy, dyaw) = scene.object_noise();
            let yaw = rng.symmetric(dyaw);
            let qpos = self.data.qpos_mut();
            qpos[a] += rng.symmetric(dx);
            qpos[a + 1] += rng.symmetric(dy);
            // Yaw about the world z, composed on the model's own orientation.
            let (c, s) = ((yaw / 2.0).cos(), (yaw / 2.0).sin());
            let [w, x, y, z] = [qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]];
            qpos[a + 3] = c * w - s * z;
            qpos[a + 4] = c * x - s * y;
            qpos[a + 5] = c * y + s * x;
            qpos[a + 6] = c * z + s * w;
        }
        for name in scene.fixtures() {
            let b = id(&self.model, scene, MjtObjBase::mjOBJ_BODY, name)?;
            let m = self.model.body_mocapid()[b];
            if m >= 0 {
                let p = &mut self.data.mocap_pos_mut()[m as usize];
                p[0] += rng.symmetric(model::FIXTURE_NOISE_M[0]);
                p[1] += rng.symmetric(model::FIXTURE_NOISE_M[1]);
            }
        }
        self.data.forward();
        self.step = 0;
        self.bad_qacc_seen = self.data.ffi().warning[5].number;
        self.arm = Device::new(q0);
        let hand_q = self.hand_actuated_q();
        self.hand_dev = Device::new(hand_q);
        Ok(())
    }

    fn hand_actuated_q(&self) -> [f64; HAND_ACTUATED] {
        let mut q = [0.0; HAND_ACTUATED];
        if let Some(h) = &self.hand {
            for i in 0..HAND_ACTUATED {
                q[i] = self.data.qpos()[h.act_qadr[i]];
            }
        }
        q
    }

    pub fn config(&self) -> WorldConfig {
        self.config
    }

    /// The task config this world was built with (table, background, lighting, distractors).
    pub fn task_config(&self) -> &TaskConfig {
        &self.task
    }

    pub fn model(&self) -> &MjModel {
        &self.model
    }

    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    pub fn has_hand(&self) -> bool {
        self.hand.is_some()
    }

    /// Steps taken since reset; also the `seq` of the current state.
    pub fn seq(&self) -> u64 {
        self.step
    }

    pub fn time_s(&self) -> f64 {
        self.data.ffi().time
    }

    /// Hands the newest arm command to the hardware; applied at the next step.
    pub fn command_arm(&mut self, cmd: &ArmTorqueCommand) {
        self.arm.receive(cmd.seq, cmd.state_seq, &cmd.tau_nm);
    }

    pub fn command_hand(&mut self, cmd: &HandActuatorCommand) {
        self.hand_dev.receive(cmd.seq, cmd.state_seq, &cmd.tau_nm);
    }

    /// Commands refused because they held a non-finite torque.
    pub fn rejected_commands(&self) -> u64 {
        self.arm.rejected + self.hand_dev.rejected
    }

    pub fn arm_q(&self) -> [f64; ARM_JOINTS] {
        let mut q = [0.0; ARM_JOINTS];
        for i in 0..ARM_JOINTS {
            q[i] = self.data.qpos()[self.arm_qadr[i]];
        }
        q
    }

    pub fn arm_dq(&self) -> [f64; ARM_JOINTS] {
        let mut dq = [0.0; ARM_JOINTS];
        for i in 0..ARM_JOINTS {
            dq[i] = self.data.qvel()[self.arm_dadr[i]];
        }
        dq
    }

    pub fn arm_mode(&self) -> ControlMode {
        self.arm.mode()
    }

    pub fn hand_mode(&self) -> ControlMode {
        self.hand_dev.mode()
    }

    /// Position of a site in the world (base) frame, metres.
    pub fn site_pos(&self, name: &str) -> Option<[f64; 3]> {
        let s = self.model.name_to_id(MjtObjBase::mjOBJ_SITE, name)?;
        Some(self.data.site_xpos()[s])
    }

    /// Position of a body in the world frame.
    pub fn body_pos(&self, name: &str) -> Option<[f64; 3]> {
        let b = self.model.name_to_id(MjtObjBase::mjOBJ_BODY, name)?;
        Some(self.data.xpos()[b])
    }

    /// One 1 ms hardware tick: take the newest commands, run the watchdogs, set the actuators
    /// (command torques, or the brake), step the physics.
    pub fn step(&mut self) -> Result<(), StepFault> {
        let q = self.arm_q();
        let dq = self.arm_dq();
        self.arm.update(self.step, &q);
        for i in 0..ARM_JOINTS {
            let tau = if self.arm.braked {
                ARM_BRAKE_KP[i] * (self.arm.hold[i] - q[i]) - ARM_BRAKE_KD[i] * dq[i]
            } else {
                self.arm.tau[i]
            };
            // MuJoCo clamps to ctrlrange (+-87 / +-12 Nm) itself.
            self.data.ctrl_mut()[self.arm_act[i]] = tau;
        }
        if let Some(h) = &self.hand {
            let mut hq = [0.0; HAND_ACTUATED];
            for i in 0..HAND_ACTUATED {
                hq[i] = self.data.qpos()[h.act_qadr[i]];
            }
            self.hand_dev.update(self.step, &hq);
            for i in 0..HAND_ACTUATED {
                let tau = if self.hand_dev.braked {
                    HAND_BRAKE_KP * (self.hand_dev.hold[i] - hq[i])
                        - HAND_BRAKE_KD * self.data.qvel()[h.act_dadr[i]]
                } else {
                    self.hand_dev.tau[i]
                };
                self.data.ctrl_mut()[h.act[i]] = tau;
            }
        }
        self.data.step();
        self.step += 1;
        let bad = self.data.ffi().warning[5].number;
        if bad != self.bad_qacc_seen {
            self.bad_qacc_seen = bad;
            return Err(StepFault::Unstable { step: self.step });
        }
        Ok(())
    }

    /// Writes the arm's hardware state (`stamp_ns` is the caller's).
    pub fn arm_state(&self, out: &mut ArmHardwareState) {
        out.seq = self.step;
        out.q_rad = self.arm_q();
        out.dq_rad_s = self.arm_dq();
        let qfrc = self.data.qfrc_actuator();
        for i in 0..ARM_JOINTS {
            out.tau_measured_nm[i] = qfrc[self.arm_dadr[i]];
        }
        out.applied_command_seq = self.arm.applied_seq;
        out.mode = self.arm.mode() as u32;
    }

    /// Writes the world's kinematic state for renderers (`stamp_ns` is the caller's).
    pub fn world_state(&self, out: &mut SimWorldState) {
        let qpos = self.data.qpos();
        let nq = qpos.len().min(MAX_QPOS);
        out.seq = self.step;
        out.scene.set(self.config.scene.name());
        out.seed = self.config.seed;
        out.nq = nq as u32;
        out.qpos[..nq].copy_from_slice(&qpos[..nq]);
        out.qpos[nq..].fill(0.0);
    }

    /// Poses this world as `state` says (a renderer's copy of the sim's world): rebuilds it for
    /// the sim's seed if that changed (task config and fixtures come from the seed), copies
    /// `qpos`, and computes the body, geom, camera and light poses (`mj_kinematics` +
    /// `mj_camlight`; no dynamics). Errors name what does not match.
    pub fn pose_from(&mut self, state: &SimWorldState) -> Result<(), PoseMismatch> {
        let scene = self.config.scene;
        if state.scene.as_str() != scene.name() {
            return Err(PoseMismatch::Scene {
                ours: scene.name(),
                theirs: state.scene,
            });
        }
        if state.seed != self.config.seed {
            // Rare: once per new episode seed. Its distractors change nq, so this comes first.
            self.reset(state.seed).map_err(|_| PoseMismatch::Reset {
                scene: scene.name(),
            })?;
        }
        let nq = self.data.qpos().len();
        if state.nq as usize != nq {
            return Err(PoseMismatch::Nq {
                scene: scene.name(),
                ours: nq,
                theirs: state.nq,
            });
        }
        self.data.qpos_mut().copy_from_slice(state.qpos());
        self.data.kinematics();
        self.data.camlight();
        Ok(())
    }

    /// Writes the hand's hardware state; false (and `out` untouched) when the scene has no hand.
    pub fn hand_state(&self, out: &mut HandHardwareState) -> bool {
        let Some(h) = &self.hand else { return false };
        let (qpos, qvel, sensors) = (self.data.qpos(), self.data.qvel(), self.data.sensordata());
        out.seq = self.step;
        for i in 0..HAND_JOINTS {
            out.joints_rad[i] = qpos[h.joint_qadr[i]];
        }
        for i in 0..HAND_ACTUATED {
            out.actuated_rad[i] = qpos[h.act_qadr[i]];
            out.actuated_vel_rad_s[i] = qvel[h.act_dadr[i]];
        }
        for i in 0..5 {
            out.fingertip_force_n[i] = sensors[h.touch_adr[i]];
        }
        out.mode = self.hand_dev.mode() as u32;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_world_state_poses_another_copy_of_the_world() {
        let cfg = WorldConfig {
            scene: Scene::Bottles,
            seed: 5,
        };
        let mut sim = World::new(cfg).unwrap();
        for _ in 0..50 {
            sim.step().unwrap();
        }
        let mut s = SimWorldState::default();
        sim.world_state(&mut s);
        assert_eq!((s.seq, s.scene.as_str(), s.seed), (50, "bottles", 5));
        assert_eq!(s.nq as usize, sim.data().qpos().len());
        assert!(s.nq as usize <= MAX_QPOS);
        // A renderer's copy, loaded with another seed: takes the sim's seed (fixture poses) and pose.
        let mut copy = World::new(WorldConfig {
            scene: Scene::Bottles,
            seed: 0,
        })
        .unwrap();
        copy.pose_from(&s).unwrap();
        assert_eq!(copy.config().seed, 5);
        // After mj_step the sim's own xpos are those of the step's start; bring them to qpos.
        sim.data_mut().kinematics();
        for body in ["hand_mount", "bin_green", "bottle_a"] {
            let (a, b) = (sim.body_pos(body).unwrap(), copy.body_pos(body).unwrap());
            assert!(
                (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12),
                "{body}: {a:?} vs {b:?}"
            );
        }
        let mut other = World::new(WorldConfig {
            scene: Scene::Table,
            seed: 5,
        })
        .unwrap();
        let e = other.pose_from(&s).unwrap_err().to_string();
        assert!(e.contains("\"bottles\"") && e.contains("\"table\""), "{e}");
    }
}
