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
//! Battery (paper: "inserted into the designated slot and ... flush with the rack (fully punched
//! in)"): the cell lies on the slot's floor, inside its walls, below the spring latches it can
//! only pass when pushed, out of the hand and at rest. A cell in the slot but still on the
//! latches is `not_seated` (the final push is missing); let go over the holder otherwise, it is
//! a misalignment; the rest as for bread.
//!
//! Bottles (paper: "inserted into a free slot in the rack and remain upright"): the bottle stands
//! upright on the floor of a slot no other bottle took at reset, out of the hand and at rest. A
//! bottle let go into a slot but tilted or hung on a wall, or let go over the rack, is a
//! misalignment.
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
    /// Scenes with no task (`arm`, `table`).
    None,
    Bread(PlaceMonitor),
    Battery(InsertMonitor),
    Bottles(SlotMonitor),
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
            Scene::Battery => TaskMonitor::Battery(InsertMonitor::new(
                scene,
                model,
                InsertNames {
                    object_joint: "battery_free",
                    object_body: "battery",
                    object_geom: "battery_c",
                    target_body: "holder",
                    floor_geom: "holder_floor",
                    wall_x_geom: "holder_wall_px",
                    wall_y_geom: "holder_wall_py",
                },
            )?),
            Scene::Bottles => TaskMonitor::Bottles(SlotMonitor::new(
                scene,
                model,
                SlotNames {
                    object_joint: "bottle_free",
                    object_body: "bottle",
                    object_geom: "bottle_body",
                    target_body: "rack",
                    floor_geom: "rack_floor",
                    wall_geom: "rack_wall_py",
                    slot_sites: &["rack_slot_0", "rack_slot_1", "rack_slot_2", "rack_slot_3"],
                    occupants: &["occupant_0", "occupant_1", "occupant_2", "occupant_3"],
                },
            )?),
            Scene::Arm | Scene::Table => TaskMonitor::None,
        })
    }

    /// Takes the world after a step (or at reset, to start from).
    pub fn observe(&mut self, model: &MjModel, data: &MjData<Arc<MjModel>>) {
        match self {
            TaskMonitor::None => {}
            TaskMonitor::Bread(m) => m.held.observe(model, data),
            TaskMonitor::Battery(m) => m.held.observe(model, data),
            TaskMonitor::Bottles(m) => m.observe(model, data),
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
            TaskMonitor::Battery(m) => m.outcome(out),
            TaskMonitor::Bottles(m) => m.outcome(out),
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

/// One task object and what touches it, followed step by step: the part of a judgement that
/// every task shares.
pub struct TrackedObject {
    qadr: usize,
    dadr: usize,
    object: usize,
    target: usize,
    floor_geom: usize,
    robot_root: usize,
    start_z: Option<f64>,
    max_lift: f64,
    /// Fastest the object moved when it first met the target (0: not yet).
    impact: f64,
    touching_target: bool,
    on_floor: bool,
    in_hand: bool,
    /// Where the object was when the hand last let go of it while lifted.
    released_at: Option<[f64; 3]>,
    pos: [f64; 3],
    speed: f64,
    /// The target's body position (a mocap body that is never rotated).
    target_pos: [f64; 3],
}

impl TrackedObject {
    fn new(
        scene: Scene,
        model: &MjModel,
        object_joint: &str,
        object_body: &str,
        target_body: &str,
        floor_geom: &str,
    ) -> Result<Self, SceneError> {
        let joint = id(model, scene, MjtObjBase::mjOBJ_JOINT, object_joint)?;
        let arm = id(
            model,
            scene,
            MjtObjBase::mjOBJ_JOINT,
            crate::model::ARM_JOINT_NAMES[0],
        )?;
        Ok(Self {
            qadr: model.jnt_qposadr()[joint] as usize,
            dadr: model.jnt_dofadr()[joint] as usize,
            object: id(model, scene, MjtObjBase::mjOBJ_BODY, object_body)?,
            target: id(model, scene, MjtObjBase::mjOBJ_BODY, target_body)?,
            floor_geom: id(model, scene, MjtObjBase::mjOBJ_GEOM, floor_geom)?,
            robot_root: model.body_rootid()[model.jnt_bodyid()[arm] as usize] as usize,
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

    /// A point's offset from the target, in its (unrotated) frame.
    fn local(&self, p: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|i| p[i] - self.target_pos[i])
    }

    /// Within `margin` of the target's footprint (`half`: its half-extents x, y).
    fn over(&self, p: [f64; 3], half: [f64; 2], margin: f64) -> bool {
        let d = self.local(p);
        d[0].abs() < half[0] + margin && d[1].abs() < half[1] + margin
    }

    /// The failure of an object that is not where the task wants it, as far as the shared part
    /// tells: never lifted, still held, or let go away from the target; `None` when it was let
    /// go over the target, or (`touch_counts`) lies on it (the task says what that is).
    fn failure_before_target(
        &self,
        footprint: [f64; 2],
        touch_counts: bool,
    ) -> Option<TaskFailure> {
        if self.max_lift < LIFTED_M {
            Some(TaskFailure::NoGrasp)
        } else if self.in_hand {
            Some(TaskFailure::NotReleased)
        } else if (touch_counts && self.touching_target)
            || self
                .released_at
                .is_some_and(|p| self.over(p, footprint, OVER_TARGET_MARGIN_M))
        {
            None
        } else {
            Some(TaskFailure::UnstableGrasp)
        }
    }

    fn write(&self, out: &mut SimTaskOutcome, success: bool, failure: TaskFailure, inside: bool) {
        out.verdict = if success {
            TaskVerdict::Succeeded
        } else {
            TaskVerdict::NotYet
        } as u32;
        out.failure = if success { TaskFailure::None } else { failure } as u32;
        out.object_pos_m = self.pos;
        out.max_lift_m = self.max_lift;
        out.impact_speed_m_s = self.impact;
        out.in_target = inside as u32;
        out.in_hand = self.in_hand as u32;
    }
}

/// A box container's inside, in its (never rotated) body's frame, measured from its geoms'
/// placement: a floor, and walls at +x and +y whose inner faces bound the inside.
struct Container {
    /// Half-extents x, y of the inside, and the walls' top.
    inner_half: [f64; 2],
    rim_z: f64,
    /// The floor's top.
    floor_z: f64,
    /// The floor's half-extents (the footprint), for "over the target".
    outer_half: [f64; 2],
}

impl Container {
    fn measure(model: &MjModel, floor: usize, wall_x: usize, wall_y: usize) -> Self {
        let (pos, size) = (model.geom_pos(), model.geom_size());
        Self {
            inner_half: [
                pos[wall_x][0].abs() - size[wall_x][0],
                pos[wall_y][1].abs() - size[wall_y][1],
            ],
            rim_z: pos[wall_x][2] + size[wall_x][2],
            floor_z: pos[floor][2] + size[floor][2],
            outer_half: [size[floor][0], size[floor][1]],
        }
    }
}

/// Pick an object and place it in an open container.
pub struct PlaceMonitor {
    held: TrackedObject,
    basket: Container,
}

impl PlaceMonitor {
    pub fn new(scene: Scene, model: &MjModel, names: PlaceNames) -> Result<Self, SceneError> {
        let held = TrackedObject::new(
            scene,
            model,
            names.object_joint,
            names.object_body,
            names.target_body,
            names.floor_geom,
        )?;
        let wall_x = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.wall_x_geom)?;
        let wall_y = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.wall_y_geom)?;
        Ok(Self {
            basket: Container::measure(model, held.floor_geom, wall_x, wall_y),
            held,
        })
    }

    fn inside(&self) -> bool {
        let (d, b) = (self.held.local(self.held.pos), &self.basket);
        d[0].abs() < b.inner_half[0]
            && d[1].abs() < b.inner_half[1]
            && d[2] > b.floor_z
            && d[2] < b.rim_z
    }

    fn outcome(&self, out: &mut SimTaskOutcome) {
        let h = &self.held;
        let inside = self.inside();
        let gentle = h.impact <= GENTLE_IMPACT_M_S;
        let success = inside && h.on_floor && !h.in_hand && h.speed < SETTLED_M_S && gentle;
        let failure = if h.max_lift >= LIFTED_M && !h.in_hand && inside && !gentle {
            TaskFailure::RoughPlacement
        } else if inside && h.max_lift >= LIFTED_M && !h.in_hand {
            // Let go into the basket and not at rest on its floor.
            TaskFailure::Misalignment
        } else {
            // Let go over the basket: on a wall, on the rim.
            h.failure_before_target(self.basket.outer_half, false)
                .unwrap_or(TaskFailure::Misalignment)
        };
        h.write(out, success, failure, inside);
    }
}

/// The MJCF names an insertion monitor reads.
pub struct InsertNames {
    pub object_joint: &'static str,
    pub object_body: &'static str,
    /// The object's collision geom (its radius is the seated height's).
    pub object_geom: &'static str,
    /// The holder (a mocap body: its pose is fixed for the episode).
    pub target_body: &'static str,
    /// The slot's floor.
    pub floor_geom: &'static str,
    /// A side wall (+x) and an end wall (+y) of the slot: their inner faces bound it.
    pub wall_x_geom: &'static str,
    pub wall_y_geom: &'static str,
}

/// A seated object's centre may stand this much higher above the slot floor than its radius
/// (contact softness, a cell resting a little tilted). A cell held up by the latches stands 9 mm
/// higher.
pub const SEATED_TOLERANCE_M: f64 = 0.0015;

/// Insert an object into a slot, pushed home past its latches.
pub struct InsertMonitor {
    held: TrackedObject,
    /// The slot (its walls' top is `rim_z`) and the holder's footprint.
    slot: Container,
    /// The object's radius: its centre's height above the floor when it lies seated.
    radius: f64,
}

impl InsertMonitor {
    pub fn new(scene: Scene, model: &MjModel, names: InsertNames) -> Result<Self, SceneError> {
        let held = TrackedObject::new(
            scene,
            model,
            names.object_joint,
            names.object_body,
            names.target_body,
            names.floor_geom,
        )?;
        let geom = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.object_geom)?;
        let wall_x = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.wall_x_geom)?;
        let wall_y = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.wall_y_geom)?;
        Ok(Self {
            slot: Container::measure(model, held.floor_geom, wall_x, wall_y),
            radius: model.geom_size()[geom][0],
            held,
        })
    }

    /// Between the slot's walls, its centre below their top (a cell lying across the slot
    /// stands higher).
    fn in_slot(&self) -> bool {
        let (d, s) = (self.held.local(self.held.pos), &self.slot);
        d[0].abs() < s.inner_half[0] && d[1].abs() < s.inner_half[1] && d[2] < s.rim_z
    }

    /// Down on the slot's floor, past the latches.
    fn seated(&self) -> bool {
        let d = self.held.local(self.held.pos);
        self.in_slot() && d[2] < self.slot.floor_z + self.radius + SEATED_TOLERANCE_M
    }

    fn outcome(&self, out: &mut SimTaskOutcome) {
        let h = &self.held;
        let seated = self.seated();
        let success = seated && h.on_floor && !h.in_hand && h.speed < SETTLED_M_S;
        let failure = if h.max_lift >= LIFTED_M && !h.in_hand && self.in_slot() && !seated {
            TaskFailure::NotSeated
        } else {
            // A cell set down on the holder is never 3 cm above its start: lying on the holder
            // counts as let go over it (across the walls, beside the slot).
            h.failure_before_target(self.slot.outer_half, true)
                .unwrap_or(TaskFailure::Misalignment)
        };
        h.write(out, success, failure, seated);
    }
}

/// The MJCF names a slot monitor reads.
pub struct SlotNames {
    pub object_joint: &'static str,
    pub object_body: &'static str,
    /// The object's upright body (a cylinder along its body's z: its half-length is the standing
    /// centre's height).
    pub object_geom: &'static str,
    /// The rack (a mocap body, never rotated).
    pub target_body: &'static str,
    pub floor_geom: &'static str,
    /// A long wall of the rack: its top is the slots' rim.
    pub wall_geom: &'static str,
    /// Each slot's centre on the rack's floor.
    pub slot_sites: &'static [&'static str; SLOTS],
    /// The mocap body standing in each slot when it is taken.
    pub occupants: &'static [&'static str; SLOTS],
}

/// Slots of a rack.
pub const SLOTS: usize = 4;
/// Upright: the object's axis within this of the vertical (rad); a bottle leaning on a slot's
/// wall leans about 10 degrees.
pub const UPRIGHT_RAD: f64 = 0.35;
/// A slot is taken when its occupant stands within this of the slot's centre (m).
const TAKEN_WITHIN_M: f64 = 0.02;

/// Put an object upright into a free slot of a rack.
pub struct SlotMonitor {
    held: TrackedObject,
    slot_sites: [usize; SLOTS],
    occupants: [usize; SLOTS],
    /// Half of a slot's inside (square), its rim's and floor's height in the rack's frame.
    slot_half: f64,
    rim_z: f64,
    floor_z: f64,
    outer_half: [f64; 2],
    half_length: f64,
    /// Read at each step: the slots' centres, which are taken, the object's axis' z component.
    slots: [[f64; 3]; SLOTS],
    taken: [bool; SLOTS],
    axis_z: f64,
}

impl SlotMonitor {
    pub fn new(scene: Scene, model: &MjModel, names: SlotNames) -> Result<Self, SceneError> {
        let held = TrackedObject::new(
            scene,
            model,
            names.object_joint,
            names.object_body,
            names.target_body,
            names.floor_geom,
        )?;
        let geom = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.object_geom)?;
        let wall = id(model, scene, MjtObjBase::mjOBJ_GEOM, names.wall_geom)?;
        let mut slot_sites = [0; SLOTS];
        let mut occupants = [0; SLOTS];
        for i in 0..SLOTS {
            slot_sites[i] = id(model, scene, MjtObjBase::mjOBJ_SITE, names.slot_sites[i])?;
            occupants[i] = id(model, scene, MjtObjBase::mjOBJ_BODY, names.occupants[i])?;
        }
        let (pos, size) = (model.geom_pos(), model.geom_size());
        let site_pos = model.site_pos();
        let floor = held.floor_geom;
        // A slot's inside: from its centre to the inner face of the long wall.
        let slot_half = pos[wall][1].abs() - size[wall][1] - site_pos[slot_sites[0]][1].abs();
        Ok(Self {
            slot_sites,
            occupants,
            slot_half,
            rim_z: pos[wall][2] + size[wall][2],
            floor_z: pos[floor][2] + size[floor][2],
            outer_half: [size[floor][0], size[floor][1]],
            half_length: size[geom][1],
            slots: [[0.0; 3]; SLOTS],
            taken: [false; SLOTS],
            axis_z: 0.0,
            held,
        })
    }

    fn observe(&mut self, model: &MjModel, data: &MjData<Arc<MjModel>>) {
        self.held.observe(model, data);
        let (sites, bodies) = (data.site_xpos(), data.xpos());
        for i in 0..SLOTS {
            self.slots[i] = sites[self.slot_sites[i]];
            let o = bodies[self.occupants[i]];
            self.taken[i] = (o[0] - self.slots[i][0]).hypot(o[1] - self.slots[i][1])
                < TAKEN_WITHIN_M
                && o[2] > self.slots[i][2];
        }
        // The body's z axis in the world: the third column of its row-major rotation.
        self.axis_z = data.xmat()[self.held.object][8];
    }

    /// The slot the object's centre is in (between its walls, below their rim).
    fn slot(&self) -> Option<usize> {
        let p = self.held.pos;
        let d = self.held.local(p);
        if d[2] >= self.rim_z + self.half_length {
            return None;
        }
        (0..SLOTS).find(|&i| {
            let c = self.slots[i];
            (p[0] - c[0]).abs() < self.slot_half && (p[1] - c[1]).abs() < self.slot_half
        })
    }

    /// Standing upright on the slot's floor.
    fn standing(&self) -> bool {
        let d = self.held.local(self.held.pos);
        self.axis_z > UPRIGHT_RAD.cos()
            && d[2] < self.floor_z + self.half_length + SEATED_TOLERANCE_M
    }

    fn outcome(&self, out: &mut SimTaskOutcome) {
        let h = &self.held;
        let slot = self.slot();
        let placed = slot.is_some_and(|i| !self.taken[i]) && self.standing();
        let success = placed && h.on_floor && !h.in_hand && h.speed < SETTLED_M_S;
        let on_rack = slot.is_some() || h.over(h.pos, self.outer_half, 0.0);
        let failure = if h.max_lift >= LIFTED_M && !h.in_hand && on_rack {
            // In a slot and not standing in it (tilted, hung on a wall), or lying on the rack
            // (across its slots, on the bottles in it).
            TaskFailure::Misalignment
        } else {
            h.failure_before_target(self.outer_half, true)
                .unwrap_or(TaskFailure::Misalignment)
        };
        h.write(out, success, failure, placed);
    }
}
