//! The task's success and failure, measured on the simulated world by the paper's criteria: the
//! sim steps a [`TaskMonitor`] beside its world (every physics step, so a first touch is caught
//! at the step it happens) and publishes its [`SimTaskOutcome`] for the recorder and the
//! evaluation tools.
//!
//! Bread (paper: "bread placed gently inside the container"): the loaf rests inside the basket's
//! walls, below their rim, on the basket's floor, out of the hand, and it met the basket no faster
//! than [`GENTLE_IMPACT_M_S`]. An episode that is no success is classified by the paper's
//! taxonomy where the sim can tell: never lifted (no grasp), lifted and lost away from the basket
//! (unstable grasp), let go over the basket but not inside it (misalignment); and two of ours:
//! inside after a hard landing (rough placement), still held (not released).
//!
//! Nothing here allocates after [`TaskMonitor::new`]: it reads positions, velocities and the
//! contact list MuJoCo already computed for the step.

use crate::SceneError;
use crate::instance::id;
use crate::model::Scene;
use mujoco_rs::prelude::*;
use station_msgs::{SimTaskOutcome, TaskFailure, TaskVerdict};
use std::sync::Arc;

/// The fastest a placed object may meet its target and still be "placed gently": 1 m/s is the
/// speed of a 5 cm drop, a loaf let go a hand's width above the basket floor. Ours: the paper
/// gives no number.
pub const GENTLE_IMPACT_M_S: f64 = 1.0;
/// Lifted: the object's centre this far above its start height (the loaf is 8 cm high; pushed
/// or tipped over it rises by less).
pub const LIFTED_M: f64 = 0.03;
/// Resting: slower than this (m/s).
pub const SETTLED_M_S: f64 = 0.02;
/// A release within this distance of the target's footprint (m) counts as "let go over the
/// target" (misalignment), farther away as a lost grasp.
pub const OVER_TARGET_MARGIN_M: f64 = 0.05;

/// The judge of one scene's task, stepped beside the world.
pub enum TaskMonitor {
    /// Scenes with no task (`arm`, `table`) and tasks not judged yet (`bottles`, `battery`).
    None,
    Bread(PlaceMonitor),
}

impl TaskMonitor {
    /// The monitor of `scene`'s task; an error names a missing element of its model.
    pub fn new(scene: Scene, model: &MjModel) -> Result<Self, SceneError> {
        Ok(match scene {
            Scene::Bread => TaskMonitor::Bread(PlaceMonitor::new(
                scene,
                model,
                PlaceNames {
                    object_joint: "bread_free",
                    object_body: "bread",
                    target_body: "basket",
                    floor_geom: "basket_bottom",
                    wall_x_geom: "basket_wall_px",
                    wall_y_geom: "basket_wall_py",
                },
            )?),
            _ => TaskMonitor::None,
        })
    }

    /// Takes the world after a step (or at reset, to start from).
    pub fn observe(&mut self, model: &MjModel, data: &MjData<Arc<MjModel>>) {
        if let TaskMonitor::Bread(m) = self {
            m.observe(model, data);
        }
    }

    /// Writes the judgement so far (`seq`, `stamp_ns`, `seed` and `scene` are the caller's).
    pub fn outcome(&self, out: &mut SimTaskOutcome) {
        match self {
            TaskMonitor::None => {
                out.verdict = TaskVerdict::NoTask as u32;
                out.failure = TaskFailure::None as u32;
            }
            TaskMonitor::Bread(m) => m.outcome(out),
        }
    }
}

/// The MJCF names a pick-and-place monitor reads.
pub struct PlaceNames {
    pub object_joint: &'static str,
    pub object_body: &'static str,
    /// The container (a mocap body: its pose is fixed for the episode).
    pub target_body: &'static str,
    pub floor_geom: &'static str,
    /// The walls at +x and +y of the container: their inner faces bound the inside.
    pub wall_x_geom: &'static str,
    pub wall_y_geom: &'static str,
}

/// Pick an object and place it in an open container.
pub struct PlaceMonitor {
    qadr: usize,
    dadr: usize,
    object: usize,
    target: usize,
    floor_geom: usize,
    robot_root: usize,
    /// Inside of the container, in its frame: half-extents x, y, and the rim's height.
    inner_half: [f64; 2],
    rim_z: f64,
    floor_z: f64,
    /// The container's half-extents (its footprint), for "over the target".
    outer_half: [f64; 2],
    start_z: Option<f64>,
    max_lift: f64,
    impact: f64,
    touching_target: bool,
    on_floor: bool,
    in_hand: bool,
    /// Where the object was when the hand last let go of it while lifted.
    released_at: Option<[f64; 3]>,
    pos: [f64; 3],
    speed: f64,
    /// The container's body position (a mocap body that is never rotated).
    target_pos: [f64; 3],
}

impl PlaceMonitor {
    pub fn new(scene: Scene, model: &MjModel, names: PlaceNames) -> Result<Self, SceneError> {
        let joint = id(model, scene, MjtObjBase::mjOBJ_JOINT, names.object_joint)?;
        let object = id(model, scene, MjtObjBase::mjOBJ_BODY, names.object_body)?;
        let target = id(model, scene, MjtObjBase::mjOBJ_BODY, names.target_body)?;
        let floor_geom = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.floor_geom)?;
        let wall_x = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.wall_x_geom)?;
        let wall_y = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.wall_y_geom)?;
        let arm = id(
            model,
            scene,
            MjtObjBase::mjOBJ_JOINT,
            crate::model::ARM_JOINT_NAMES[0],
        )?;
        let robot_root = model.body_rootid()[model.jnt_bodyid()[arm] as usize] as usize;
        let (pos, size) = (model.geom_pos(), model.geom_size());
        let floor = floor_geom;
        // Inside is measured in the container's frame from its geoms' placement in its body.
        Ok(Self {
            qadr: model.jnt_qposadr()[joint] as usize,
            dadr: model.jnt_dofadr()[joint] as usize,
            object,
            target,
            floor_geom,
            robot_root,
            inner_half: [
                pos[wall_x][0].abs() - size[wall_x][0],
                pos[wall_y][1].abs() - size[wall_y][1],
            ],
            rim_z: pos[wall_x][2] + size[wall_x][2],
            floor_z: pos[floor][2] + size[floor][2],
            outer_half: [size[floor][0], size[floor][1]],
            start_z: None,
            max_lift: 0.0,
            impact: 0.0,
            touching_target: false,
            on_floor: false,
            in_hand: false,
            released_at: None,
            pos: [0.0; 3],
            speed: 0.0,
            target_pos: [0.0; 3],
        })
    }

    fn observe(&mut self, model: &MjModel, data: &MjData<Arc<MjModel>>) {
        let q = data.qpos();
        let v = data.qvel();
        self.pos = [q[self.qadr], q[self.qadr + 1], q[self.qadr + 2]];
        // A free joint's first three velocities are the linear velocity in the world frame.
        let lin = [v[self.dadr], v[self.dadr + 1], v[self.dadr + 2]];
        self.speed = (lin[0] * lin[0] + lin[1] * lin[1] + lin[2] * lin[2]).sqrt();
        let z0 = *self.start_z.get_or_insert(self.pos[2]);
        self.max_lift = self.max_lift.max(self.pos[2] - z0);

        let (body_of, root_of) = (model.geom_bodyid(), model.body_rootid());
        let (mut touching, mut on_floor, mut in_hand) = (false, false, false);
        for c in data.contact() {
            let (g1, g2) = (c.geom[0] as usize, c.geom[1] as usize);
            let (b1, b2) = (body_of[g1] as usize, body_of[g2] as usize);
            let (other_geom, other) = if b1 == self.object {
                (g2, b2)
            } else if b2 == self.object {
                (g1, b1)
            } else {
                continue;
            };
            if other == self.target {
                touching = true;
                on_floor |= other_geom == self.floor_geom;
            } else if root_of[other] as usize == self.robot_root {
                in_hand = true;
            }
        }
        if touching && !self.touching_target {
            self.impact = self.impact.max(self.speed);
        }
        if self.in_hand && !in_hand && self.pos[2] - z0 > LIFTED_M {
            self.released_at = Some(self.pos);
        }
        self.touching_target = touching;
        self.on_floor = on_floor;
        self.in_hand = in_hand;
        self.target_pos = data.xpos()[self.target];
    }

    /// The object's offset from the container, in its (unrotated) frame.
    fn local(&self, p: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|i| p[i] - self.target_pos[i])
    }

    fn inside(&self) -> bool {
        let d = self.local(self.pos);
        d[0].abs() < self.inner_half[0]
            && d[1].abs() < self.inner_half[1]
            && d[2] > self.floor_z
            && d[2] < self.rim_z
    }

    fn over_target(&self, p: [f64; 3]) -> bool {
        let d = self.local(p);
        d[0].abs() < self.outer_half[0] + OVER_TARGET_MARGIN_M
            && d[1].abs() < self.outer_half[1] + OVER_TARGET_MARGIN_M
    }

    fn outcome(&self, out: &mut SimTaskOutcome) {
        let inside = self.inside();
        let gentle = self.impact <= GENTLE_IMPACT_M_S;
        let success =
            inside && self.on_floor && !self.in_hand && self.speed < SETTLED_M_S && gentle;
        let failure = if success {
            TaskFailure::None
        } else if self.max_lift < LIFTED_M {
            TaskFailure::NoGrasp
        } else if self.in_hand {
            TaskFailure::NotReleased
        } else if inside && !gentle {
            TaskFailure::RoughPlacement
        } else if inside || self.released_at.is_some_and(|p| self.over_target(p)) {
            // Let go over the basket and not at rest on its floor: on a wall, on the rim.
            TaskFailure::Misalignment
        } else {
            TaskFailure::UnstableGrasp
        };
        out.verdict = if success {
            TaskVerdict::Succeeded
        } else {
            TaskVerdict::NotYet
        } as u32;
        out.failure = failure as u32;
        out.object_pos_m = self.pos;
        out.max_lift_m = self.max_lift;
        out.impact_speed_m_s = self.impact;
        out.in_target = inside as u32;
        out.in_hand = self.in_hand as u32;
    }
}
