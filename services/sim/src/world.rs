//! The simulated world: one MuJoCo model and data, stepped at 1 ms, behaving like the arm and
//! hand hardware (torques in, measured state out, a brake reflex when commands stop).
//!
//! Nothing here allocates after [`World::new`]: commands are copied into fixed arrays, states are
//! written into caller-owned messages, and MuJoCo's `mj_step` works inside its preallocated arena.

use crate::SimError;
use mujoco_rs::prelude::*;
use sim_scene::model::{self, Scene};
use sim_scene::{SceneInstance, TaskConfig, TaskMonitor};
use station_msgs::{
    ARM_JOINTS, ArmHardwareState, ArmTorqueCommand, ControlMode, HAND_ACTUATED, HAND_JOINTS,
    HandActuatorCommand, HandHardwareState, SimTaskOutcome, SimWorldState,
};
use std::sync::Arc;

pub use sim_scene::model::{ARM_Q_MAX, ARM_Q_MIN, ARM_READY_Q, ARM_START_NOISE_RAD, ARM_TAU_MAX};
pub use sim_scene::{PoseMismatch, WorldConfig};

/// Physics step (the model's `timestep`): one hardware tick.
pub const STEP_S: f64 = 0.001;

/// Steps without a fresh command after which a device brakes: 20 ms.
pub const BRAKE_AFTER_STEPS: u64 = 20;

/// The brake: a stiff joint-space PD to the pose where the device stopped, the robot's own.
const ARM_BRAKE_KP: [f64; ARM_JOINTS] = [600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0];
const ARM_BRAKE_KD: [f64; ARM_JOINTS] = [50.0, 50.0, 50.0, 50.0, 20.0, 15.0, 5.0];
const HAND_BRAKE_KP: f64 = 3.0;
const HAND_BRAKE_KD: f64 = 0.03;

/// Why a step failed. `Copy` and allocation-free, so the loop can report it without the heap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StepFault {
    /// MuJoCo found a non-finite acceleration (and reset the data): the simulation blew up.
    #[error("simulation unstable at step {step}: bad acceleration (MuJoCo reset the state)")]
    Unstable { step: u64 },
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
    /// The scene at its seed's start, then stepped.
    scene: SceneInstance,
    arm_qadr: [usize; ARM_JOINTS],
    arm_dadr: [usize; ARM_JOINTS],
    arm_act: [usize; ARM_JOINTS],
    hand: Option<HandIndex>,
    arm: Device<ARM_JOINTS>,
    hand_dev: Device<HAND_ACTUATED>,
    step: u64,
    bad_qacc_seen: i32,
    /// The task's judge, stepped with the physics.
    monitor: TaskMonitor,
}

fn id(model: &MjModel, scene: Scene, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    model.name_to_id(kind, name).ok_or_else(|| SimError::Model {
        scene: scene.name(),
        message: format!("no {kind:?} named {name:?}"),
    })
}

impl World {
    /// Builds the world of `config.seed`: its scene at the seed's start pose
    /// ([`SceneInstance::new`]), the joint and actuator indices, and the devices.
    pub fn new(config: WorldConfig) -> Result<Self, SimError> {
        let scene_instance = SceneInstance::new(config)?;
        let model = scene_instance.model();
        let scene = config.scene;
        let joint = |name: &str| id(model, scene, MjtObjBase::mjOBJ_JOINT, name);
        let actuator = |name: &str| id(model, scene, MjtObjBase::mjOBJ_ACTUATOR, name);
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
                let s = id(model, scene, MjtObjBase::mjOBJ_SENSOR, name)?;
                h.touch_adr[i] = model.sensor_adr()[s] as usize;
            }
            Some(h)
        } else {
            None
        };
        let monitor = TaskMonitor::new(scene, model)?;
        let mut world = World {
            scene: scene_instance,
            arm_qadr,
            arm_dadr,
            arm_act,
            hand,
            arm: Device::new([0.0; ARM_JOINTS]),
            hand_dev: Device::new([0.0; HAND_ACTUATED]),
            step: 0,
            bad_qacc_seen: 0,
            monitor,
        };
        let q0 = world.arm_q();
        world.start(q0);
        Ok(world)
    }

    /// Puts the world back to its start: robot start pose and object poses drawn from `seed`.
    /// Another seed has another task config, so another model: the world is rebuilt (this
    /// allocates; a reset to the same seed does not).
    pub fn reset(&mut self, seed: u64) -> Result<(), SimError> {
        if seed != self.scene.config().seed {
            *self = World::new(WorldConfig {
                scene: self.scene.config().scene,
                seed,
            })?;
            return Ok(());
        }
        let q0 = self.scene.reset(seed)?;
        self.start(q0);
        Ok(())
    }

    /// Stages `failure` on the start ([`SceneInstance::stage`]): a self-correction episode's
    /// start, the devices at rest at the staged pose. Call it after `new` or `reset`.
    pub fn stage(
        &mut self,
        failure: station_msgs::StagedFailure,
    ) -> Result<sim_scene::stage::Staged, SimError> {
        let staged = self.scene.stage(failure)?;
        self.start(staged.arm_q);
        Ok(staged)
    }

    /// The devices and the step count at the start pose (the scene is already there).
    fn start(&mut self, arm_q0: [f64; ARM_JOINTS]) {
        self.step = 0;
        self.bad_qacc_seen = self.scene.data().ffi().warning[5].number;
        self.arm = Device::new(arm_q0);
        let hand_q = self.hand_actuated_q();
        self.hand_dev = Device::new(hand_q);
        // A fresh judge from the start pose (no heap: it only holds indices and numbers).
        if let Ok(monitor) = TaskMonitor::new(self.scene.config().scene, self.scene.model()) {
            self.monitor = monitor;
        }
        self.monitor.observe(self.scene.model(), self.scene.data());
    }

    fn hand_actuated_q(&self) -> [f64; HAND_ACTUATED] {
        let mut q = [0.0; HAND_ACTUATED];
        if let Some(h) = &self.hand {
            for i in 0..HAND_ACTUATED {
                q[i] = self.scene.data().qpos()[h.act_qadr[i]];
            }
        }
        q
    }

    pub fn config(&self) -> WorldConfig {
        self.scene.config()
    }

    /// The task config this world was built with (table, background, lighting, distractors).
    pub fn task_config(&self) -> &TaskConfig {
        self.scene.task_config()
    }

    pub fn model(&self) -> &MjModel {
        self.scene.model()
    }

    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        self.scene.data()
    }

    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        self.scene.data_mut()
    }

    /// The scene this world steps.
    pub fn scene(&self) -> &SceneInstance {
        &self.scene
    }

    pub fn has_hand(&self) -> bool {
        self.hand.is_some()
    }

    /// Steps taken since reset; also the `seq` of the current state.
    pub fn seq(&self) -> u64 {
        self.step
    }

    pub fn time_s(&self) -> f64 {
        self.scene.data().ffi().time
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
            q[i] = self.scene.data().qpos()[self.arm_qadr[i]];
        }
        q
    }

    pub fn arm_dq(&self) -> [f64; ARM_JOINTS] {
        let mut dq = [0.0; ARM_JOINTS];
        for i in 0..ARM_JOINTS {
            dq[i] = self.scene.data().qvel()[self.arm_dadr[i]];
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
        self.scene.site_pos(name)
    }

    /// Position of a body in the world frame.
    pub fn body_pos(&self, name: &str) -> Option<[f64; 3]> {
        self.scene.body_pos(name)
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
            self.scene.data_mut().ctrl_mut()[self.arm_act[i]] = tau;
        }
        if let Some(h) = &self.hand {
            let mut hq = [0.0; HAND_ACTUATED];
            for i in 0..HAND_ACTUATED {
                hq[i] = self.scene.data().qpos()[h.act_qadr[i]];
            }
            self.hand_dev.update(self.step, &hq);
            for i in 0..HAND_ACTUATED {
                let tau = if self.hand_dev.braked {
                    HAND_BRAKE_KP * (self.hand_dev.hold[i] - hq[i])
                        - HAND_BRAKE_KD * self.scene.data().qvel()[h.act_dadr[i]]
                } else {
                    self.hand_dev.tau[i]
                };
                self.scene.data_mut().ctrl_mut()[h.act[i]] = tau;
            }
        }
        self.scene.data_mut().step();
        self.step += 1;
        self.monitor.observe(self.scene.model(), self.scene.data());
        let bad = self.scene.data().ffi().warning[5].number;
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
        let qfrc = self.scene.data().qfrc_actuator();
        for i in 0..ARM_JOINTS {
            out.tau_measured_nm[i] = qfrc[self.arm_dadr[i]];
        }
        out.applied_command_seq = self.arm.applied_seq;
        out.mode = self.arm.mode() as u32;
    }

    /// Writes the world's kinematic state for renderers (`stamp_ns` is the caller's).
    pub fn world_state(&self, out: &mut SimWorldState) {
        self.scene.world_state(self.step, out);
    }

    /// Writes the sim's judgement of the task so far (`stamp_ns` is the caller's).
    pub fn task_outcome(&self, out: &mut SimTaskOutcome) {
        out.seq = self.step;
        out.seed = self.scene.config().seed;
        out.scene.set(self.scene.config().scene.name());
        self.monitor.outcome(out);
    }

    /// Writes the hand's hardware state; false (and `out` untouched) when the scene has no hand.
    pub fn hand_state(&self, out: &mut HandHardwareState) -> bool {
        let Some(h) = &self.hand else { return false };
        let data = self.scene.data();
        let (qpos, qvel, sensors) = (data.qpos(), data.qvel(), data.sensordata());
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
    use station_msgs::MAX_QPOS;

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
        let mut copy = SceneInstance::new(WorldConfig {
            scene: Scene::Bottles,
            seed: 0,
        })
        .unwrap();
        copy.pose_from(&s).unwrap();
        assert_eq!(copy.config().seed, 5);
        // After mj_step the sim's own xpos are those of the step's start; bring them to qpos.
        sim.data_mut().kinematics();
        for body in ["hand_mount", "rack", "bottle", "occupant_0", "occupant_3"] {
            let (a, b) = (sim.body_pos(body).unwrap(), copy.body_pos(body).unwrap());
            assert!(
                (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12),
                "{body}: {a:?} vs {b:?}"
            );
        }
        let mut other = SceneInstance::new(WorldConfig {
            scene: Scene::Table,
            seed: 5,
        })
        .unwrap();
        let e = other.pose_from(&s).unwrap_err().to_string();
        assert!(e.contains("\"bottles\"") && e.contains("\"table\""), "{e}");
    }
}
