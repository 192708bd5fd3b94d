//! A compiled scene with its MuJoCo data: the seed's start pose (the robot's start joints, the
//! objects and fixtures placed), and the kinematic state renderers pose their copy from. The
//! sim's world steps one; every camera renderer poses its own, built through the same code path
//! ([`model::build`]), so a seed gives both bit-identical models and fixture poses.

use crate::SceneError;
use crate::model::{
    self, ARM_Q_MAX, ARM_Q_MIN, ARM_READY_Q, ARM_START_NOISE_RAD, Scene, SceneModel,
};
use crate::rng::Rng;
use crate::task::TaskConfig;
use mujoco_rs::prelude::*;
use station_msgs::{ARM_JOINTS, MAX_QPOS, SimWorldState};
use std::sync::Arc;

/// What the world is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WorldConfig {
    pub scene: Scene,
    pub seed: u64,
}

/// Why a [`SimWorldState`] cannot pose this scene. `Copy` and allocation-free, so a render loop
/// can report it without the heap.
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

/// The id of the element `name` of `kind` in `model`; the error names the scene and the element.
pub fn id(
    model: &MjModel,
    scene: Scene,
    kind: MjtObjBase,
    name: &str,
) -> Result<usize, SceneError> {
    model
        .name_to_id(kind, name)
        .ok_or_else(|| SceneError::Model {
            scene: scene.name(),
            message: format!("no {kind:?} named {name:?}"),
        })
}

/// One seed's compiled scene and its MuJoCo data.
pub struct SceneInstance {
    config: WorldConfig,
    task: TaskConfig,
    data: MjData<Arc<MjModel>>,
    model: Arc<MjModel>,
    arm_qadr: [usize; ARM_JOINTS],
}

impl SceneInstance {
    /// Builds the scene of `config.seed`: its task config, the model that shows it
    /// ([`model::build`]), and the seed's start pose.
    pub fn new(config: WorldConfig) -> Result<Self, SceneError> {
        let (model, task) = model::build(config.scene, config.seed)?;
        let model = Arc::new(model);
        let scene = config.scene;
        let nq = model.ffi().nq as usize;
        if nq > MAX_QPOS {
            return Err(SceneError::Model {
                scene: scene.name(),
                message: format!(
                    "nq = {nq} does not fit SimWorldState (station_msgs::MAX_QPOS = {MAX_QPOS}): \
                     raise MAX_QPOS and bump the message's version"
                ),
            });
        }
        let mut arm_qadr = [0; ARM_JOINTS];
        for (i, name) in model::ARM_JOINT_NAMES.iter().enumerate() {
            let j = id(&model, scene, MjtObjBase::mjOBJ_JOINT, name)?;
            arm_qadr[i] = model.jnt_qposadr()[j] as usize;
        }
        let data = MjData::new(model.clone());
        let mut out = Self {
            config,
            task,
            data,
            model,
            arm_qadr,
        };
        out.start()?;
        Ok(out)
    }

    /// Puts the scene back to the start of `seed` and returns the arm's start joints. Another
    /// seed has another task config, so another model: the scene is rebuilt (this allocates; a
    /// reset to the same seed does not).
    pub fn reset(&mut self, seed: u64) -> Result<[f64; ARM_JOINTS], SceneError> {
        if seed != self.config.seed {
            *self = SceneInstance::new(WorldConfig {
                scene: self.config.scene,
                seed,
            })?;
            let mut q0 = [0.0; ARM_JOINTS];
            for (q, &a) in q0.iter_mut().zip(&self.arm_qadr) {
                *q = self.data.qpos()[a];
            }
            return Ok(q0);
        }
        self.start()
    }

    /// The seed's start: robot start pose and object poses drawn from the seed.
    fn start(&mut self) -> Result<[f64; ARM_JOINTS], SceneError> {
        self.data.reset();
        let mut rng = Rng::new(self.config.seed);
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
        let mut shift = [0.0; 2];
        for name in scene.fixtures() {
            let b = id(&self.model, scene, MjtObjBase::mjOBJ_BODY, name)?;
            let m = self.model.body_mocapid()[b];
            if m >= 0 {
                shift = [
                    rng.symmetric(model::FIXTURE_NOISE_M[0]),
                    rng.symmetric(model::FIXTURE_NOISE_M[1]),
                ];
                let p = &mut self.data.mocap_pos_mut()[m as usize];
                p[0] += shift[0];
                p[1] += shift[1];
            }
        }
        let occupants = scene.slot_occupants();
        if !occupants.is_empty() {
            // Any set of taken slots but all of them, each about equally likely (the modulo's
            // bias is 1 in 2^60).
            let all = (1u64 << occupants.len()) - 1;
            let taken = rng.next_u64() % all;
            for (i, name) in occupants.iter().enumerate() {
                let b = id(&self.model, scene, MjtObjBase::mjOBJ_BODY, name)?;
                let m = self.model.body_mocapid()[b];
                if m < 0 {
                    continue;
                }
                let p = &mut self.data.mocap_pos_mut()[m as usize];
                if taken & (1 << i) != 0 {
                    p[0] += shift[0];
                    p[1] += shift[1];
                } else {
                    p[2] = model::PARKED_Z_M;
                }
            }
        }
        self.data.forward();
        Ok(q0)
    }

    pub fn config(&self) -> WorldConfig {
        self.config
    }

    /// Where each arm joint's angle is in `qpos`, J1..J7.
    pub fn arm_qpos_adr(&self) -> [usize; ARM_JOINTS] {
        self.arm_qadr
    }

    /// The task config this scene was built with (table, background, lighting, distractors).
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

    /// Writes the scene's kinematic state for renderers, as state `seq` (`stamp_ns` is the
    /// caller's).
    pub fn world_state(&self, seq: u64, out: &mut SimWorldState) {
        let qpos = self.data.qpos();
        let nq = qpos.len().min(MAX_QPOS);
        out.seq = seq;
        out.scene.set(self.config.scene.name());
        out.seed = self.config.seed;
        out.nq = nq as u32;
        out.qpos[..nq].copy_from_slice(&qpos[..nq]);
        out.qpos[nq..].fill(0.0);
    }

    /// Poses this scene as `state` says (a renderer's copy of the sim's world): rebuilds it for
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
}
