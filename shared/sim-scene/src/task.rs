//! The task config of an episode, drawn from its seed: the table (colour and surface), the
//! background (the floor's texture and colour), the lighting, and the distractors.
//!
//! The mimic-one data protocol (paper, "Data collection" 1.1-1.3, docs/architecture.md section 7)
//! varies per episode the robot's start pose and the task objects' positions (done at reset,
//! [`crate::instance`]), adds distractors "in approximately 50% of the episodes", and calls a "task
//! config" the setting: "(a) table color or type; (b) Background; (c) Lighting conditions". The
//! paper names what varies, never by how much: every range below is ours, and says why it is what
//! it is.
//!
//! A config becomes MJCF text ([`TaskConfig::mjcf`], the file `task.xml` every scene includes)
//! so that the sim and every camera renderer compile the very same model from a seed
//! ([`crate::model::build`]). Numbers are written with Rust's shortest round-trip formatting,
//! so the compiled model holds exactly the drawn values.

use crate::SceneError;
use crate::model::{ARM_READY_Q, FIXTURE_NOISE_M, Scene, SceneModel};
use crate::rng::Rng;
use mujoco_rs::prelude::*;
use std::f64::consts::PI;
use std::fmt::{self, Write as _};

/// The paper's protocol (1.3) changes the task config "about every 100 episodes": an episode
/// seed can carry the id of its config in its high 32 bits ([`episode_seed`]), and the episodes
/// of one id share table, floor and light (their distractors, start poses and object poses are
/// their own). Seeds below 2^32 are each their own config, as before.
pub fn episode_seed(config: u32, episode: u32) -> u64 {
    (u64::from(config) + 1) << 32 | u64::from(episode)
}

/// The config id of a seed made by [`episode_seed`].
pub fn config_of(seed: u64) -> Option<u64> {
    match seed >> 32 {
        0 => None,
        c => Some(c - 1),
    }
}

/// The stream table, floor and light are drawn from for a shared config.
const CONFIG_STREAM: u64 = 0xC0F1_6000;

/// Paper 1.2: distractors "in approximately 50% of the episodes".
pub const DISTRACTOR_EPISODE_FRACTION: f64 = 0.5;
/// At most this many distractors in an episode (a few household objects, not clutter). Scenes
/// whose `qpos` would not fit `SimWorldState` get fewer ([`Workspace::max_distractors`]).
pub const MAX_DISTRACTORS: usize = 3;
/// `qpos` entries of one free body (position, quaternion).
const FREE_QPOS: usize = 7;

/// Where distractors may stand (their centres): on the table (x -0.3..1.0, y -0.8..0.8), whole
/// in the overhead camera's view (it sees about x -0.3..1.2, y -0.75..0.75 at the table top;
/// the largest footprint radius is 8.5 cm), and not much beyond the Panda's reach (0.855 m):
/// "in the workspace" (paper 1.2), though a distractor need not be reachable.
const PLACE_X: (f64, f64) = (0.15, 0.9);
const PLACE_Y: (f64, f64) = (-0.65, 0.65);
const PLACE_MAX_RADIUS_M: f64 = 0.95;
/// Free space kept between a distractor and anything it must not touch (task objects at their
/// farthest randomised pose, the reach corridor, other distractors).
const CLEARANCE_M: f64 = 0.03;
/// Half-width of the corridor the hand sweeps from its start pose to each task object: the
/// palm and fingers (about 6 cm either side) plus the start pose noise (+-0.1 rad a joint moves
/// the palm by several cm).
const REACH_HALF_WIDTH_M: f64 = 0.12;
/// Around the robot's base: the lower links stand there.
const BASE_KEEP_OUT_M: f64 = 0.22;
/// Rejection-sampling tries per distractor before it is left out (deterministic either way).
const PLACE_TRIES: usize = 200;
/// Household things are light (packaged food, cups, toys): kg/m^3.
const DISTRACTOR_DENSITY: f64 = 350.0;

/// Table colours (paper 1.3a "table color or type"): common table tops (woods, laminates, a
/// dark top, coloured mats), each jittered by `TABLE_JITTER`. None is brighter than the light
/// grey arm (rgb 0.92), so the arm stays visible against the table from above.
const TABLE_COLOURS: [(&str, [f64; 3]); 8] = [
    ("oak", [0.72, 0.56, 0.38]),
    ("walnut", [0.42, 0.29, 0.19]),
    ("brown", [0.55, 0.42, 0.30]),
    ("grey", [0.50, 0.50, 0.52]),
    ("charcoal", [0.16, 0.16, 0.17]),
    ("green", [0.22, 0.42, 0.30]),
    ("blue", [0.26, 0.36, 0.55]),
    ("beige", [0.74, 0.70, 0.60]),
];
const TABLE_JITTER: f64 = 0.04;
/// Table "type": a plain top, or a mat with a grid (the texture `mat` of common.xml).
const TABLE_MAT_FRACTION: f64 = 0.3;
/// Background (1.3b): the floor around and below the table (the wrist cameras see it, the
/// overhead camera at the table's far edge). Textures of common.xml; a grey level in this range
/// (dark to light flooring) with a hue shift of at most `FLOOR_HUE`.
const FLOOR_TEXTURES: [&str; 3] = ["grid", "tiles", "speckle"];
const FLOOR_GREY: (f64, f64) = (0.25, 0.75);
const FLOOR_HUE: f64 = 0.08;
/// Lighting (1.3c): one spot light aimed at the table centre from 1.8 m. Tilt from vertical up
/// to 35 degrees (a lamp or window off to one side, still lighting the table); diffuse intensity
/// 0.45..1.0 (dim room to bright, never black or washed out in 8-bit frames with the headlight);
/// warm/cool tint up to 8 % (colour temperature); ambient 0.05..0.3.
const LIGHT_AIM: [f64; 3] = [0.4, 0.0, 0.0];
const LIGHT_DISTANCE_M: f64 = 1.8;
const LIGHT_MAX_TILT_RAD: f64 = 35.0 * PI / 180.0;
const LIGHT_DIFFUSE: (f64, f64) = (0.45, 1.0);
const LIGHT_TINT: f64 = 0.08;
const LIGHT_AMBIENT: (f64, f64) = (0.05, 0.3);

/// A coloured surface: a material's rgb and the texture it tints (none: plain).
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    pub name: &'static str,
    pub texture: Option<&'static str>,
    pub rgb: [f64; 3],
}

/// The light `top`: drawn tilt, azimuth, intensity, tint and ambient.
#[derive(Debug, Clone, PartialEq)]
pub struct Lighting {
    pub tilt_rad: f64,
    pub azimuth_rad: f64,
    pub intensity: f64,
    /// -1 cool .. +1 warm.
    pub warmth: f64,
    pub ambient: f64,
}

impl Lighting {
    /// Unit direction the light shines in (world frame).
    pub fn dir(&self) -> [f64; 3] {
        let (s, c) = self.tilt_rad.sin_cos();
        [s * self.azimuth_rad.cos(), s * self.azimuth_rad.sin(), -c]
    }

    pub fn pos(&self) -> [f64; 3] {
        let d = self.dir();
        [0, 1, 2].map(|i| LIGHT_AIM[i] - LIGHT_DISTANCE_M * d[i])
    }

    pub fn diffuse(&self) -> [f64; 3] {
        let t = LIGHT_TINT * self.warmth;
        [
            self.intensity * (1.0 + t),
            self.intensity,
            self.intensity * (1.0 - t),
        ]
    }
}

/// A distractor's shape (MuJoCo primitive sizes: half-lengths, radii).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A carton or a box of tea: half-sizes x, y, z.
    Box { half: [f64; 3] },
    /// A can or a cup.
    Cylinder { radius: f64, half_height: f64 },
    /// A fruit or a ball.
    Sphere { radius: f64 },
}

impl Shape {
    /// Radius of the circle around its footprint on the table (any yaw).
    pub fn footprint_radius(&self) -> f64 {
        match *self {
            Shape::Box { half } => half[0].hypot(half[1]),
            Shape::Cylinder { radius, .. } | Shape::Sphere { radius } => radius,
        }
    }

    /// Height of its centre when it rests on the table.
    pub fn rest_height(&self) -> f64 {
        match *self {
            Shape::Box { half } => half[2],
            Shape::Cylinder { half_height, .. } => half_height,
            Shape::Sphere { radius } => radius,
        }
    }

    fn mjcf_type(&self) -> &'static str {
        match self {
            Shape::Box { .. } => "box",
            Shape::Cylinder { .. } => "cylinder",
            Shape::Sphere { .. } => "sphere",
        }
    }

    fn mjcf_size(&self) -> String {
        match *self {
            Shape::Box { half } => format!("{} {} {}", half[0], half[1], half[2]),
            Shape::Cylinder {
                radius,
                half_height,
            } => format!("{radius} {half_height}"),
            Shape::Sphere { radius } => format!("{radius}"),
        }
    }

    /// Household-sized: boxes 4-12 cm wide and 4-14 cm tall, cans 4-9 cm across and 6-18 cm
    /// tall, balls 5-9 cm across (smaller than the loaf, the bottles' height at most).
    fn draw(rng: &mut Rng) -> Shape {
        let mut between = |lo: f64, hi: f64| lo + (hi - lo) * rng.unit();
        match between(0.0, 3.0) as u32 {
            0 => Shape::Box {
                half: [
                    between(0.02, 0.06),
                    between(0.02, 0.06),
                    between(0.02, 0.07),
                ],
            },
            1 => Shape::Cylinder {
                radius: between(0.02, 0.045),
                half_height: between(0.03, 0.09),
            },
            _ => Shape::Sphere {
                radius: between(0.025, 0.045),
            },
        }
    }
}

/// An object on the table that is no part of the task: a free body resting on the table top.
#[derive(Debug, Clone, PartialEq)]
pub struct Distractor {
    pub shape: Shape,
    pub rgb: [f64; 3],
    /// Centre on the table: x, y (z is the shape's rest height).
    pub xy: [f64; 2],
    pub yaw_rad: f64,
}

impl Distractor {
    /// Name of its body `distractor_<i>`; the free joint is `<body>_free`, the geom `<body>_geom`.
    pub fn body_name(i: usize) -> String {
        format!("distractor_{i}")
    }
}

/// The task config of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskConfig {
    pub table: Surface,
    pub floor: Surface,
    pub light: Lighting,
    pub distractors: Vec<Distractor>,
}

impl TaskConfig {
    /// The look of the scenes before task configs existed (brown table, dark grid floor, one
    /// light straight down): what [`crate::model::load`] compiles.
    pub fn plain() -> Self {
        TaskConfig {
            table: Surface {
                name: "brown",
                texture: None,
                rgb: [0.55, 0.42, 0.30],
            },
            floor: Surface {
                name: "grid",
                texture: Some("grid"),
                rgb: [0.35, 0.37, 0.40],
            },
            light: Lighting {
                tilt_rad: 0.0,
                azimuth_rad: 0.0,
                intensity: 0.8,
                warmth: 0.0,
                ambient: 0.0,
            },
            distractors: Vec::new(),
        }
    }

    /// Draws the config of episode `seed`; distractors stand where `workspace` leaves room.
    /// A seed made by [`episode_seed`] takes table, floor and light from its config id (shared
    /// by every episode of that id) and only the distractors from itself; any other seed draws
    /// all four from itself (each episode its own config).
    pub fn draw(seed: u64, workspace: &Workspace) -> Self {
        // A stream of its own: the start pose and object draws of `World::reset` stay as they were.
        let mut rng = Rng::stream(seed, TASK_STREAM);
        let mut shared = config_of(seed).map(|c| Rng::stream(c, CONFIG_STREAM));
        let look = shared.as_mut().unwrap_or(&mut rng);
        let table = draw_table(look);
        let floor = draw_floor(look);
        let light = draw_light(look);
        let distractors = draw_distractors(&mut rng, workspace);
        TaskConfig {
            table,
            floor,
            light,
            distractors,
        }
    }

    /// The MJCF of this config: the file `task.xml` that every scene includes after the robot.
    pub fn mjcf(&self) -> String {
        let mut x = String::from("<mujoco>\n  <asset>\n");
        for (name, surface, repeat) in [("table", &self.table, 4), ("floor", &self.floor, 8)] {
            let texture = surface
                .texture
                .map(|t| format!(" texture=\"{t}\" texrepeat=\"{repeat} {repeat}\""))
                .unwrap_or_default();
            let [r, g, b] = surface.rgb;
            // Writing into a String cannot fail.
            let _ = writeln!(
                x,
                "    <material name=\"{name}\"{texture} rgba=\"{r} {g} {b} 1\"/>"
            );
        }
        x.push_str("  </asset>\n  <worldbody>\n");
        let l = &self.light;
        let ([px, py, pz], [dx, dy, dz], [dr, dg, db], a) =
            (l.pos(), l.dir(), l.diffuse(), l.ambient);
        let _ = writeln!(
            x,
            "    <light name=\"top\" pos=\"{px} {py} {pz}\" dir=\"{dx} {dy} {dz}\" \
             diffuse=\"{dr} {dg} {db}\" ambient=\"{a} {a} {a}\"/>"
        );
        for (i, d) in self.distractors.iter().enumerate() {
            x.push_str(&distractor_mjcf(i, d));
        }
        x.push_str("  </worldbody>\n</mujoco>\n");
        x
    }
}

fn distractor_mjcf(i: usize, d: &Distractor) -> String {
    let name = Distractor::body_name(i);
    let [x, y] = d.xy;
    let z = d.shape.rest_height();
    let (qw, qz) = ((d.yaw_rad / 2.0).cos(), (d.yaw_rad / 2.0).sin());
    let [r, g, b] = d.rgb;
    // A ball gets rolling friction (condim 6), or the slightest touch sends it across the table.
    let rolling = if matches!(d.shape, Shape::Sphere { .. }) {
        " condim=\"6\" friction=\"1 0.005 0.002\""
    } else {
        ""
    };
    format!(
        "    <body name=\"{name}\" pos=\"{x} {y} {z}\" quat=\"{qw} 0 0 {qz}\">\n      \
         <freejoint name=\"{name}_free\"/>\n      \
         <geom name=\"{name}_geom\" class=\"object\" type=\"{}\" size=\"{}\" \
         density=\"{DISTRACTOR_DENSITY}\" rgba=\"{r} {g} {b} 1\"{rolling}/>\n    </body>\n",
        d.shape.mjcf_type(),
        d.shape.mjcf_size(),
    )
}

/// The id of the task config's random stream (`Rng::stream`): "task" in ASCII.
const TASK_STREAM: u64 = 0x7461_736b;

fn jitter(rng: &mut Rng, rgb: [f64; 3], half: f64) -> [f64; 3] {
    rgb.map(|c| (c + rng.symmetric(half)).clamp(0.0, 1.0))
}

fn within(rng: &mut Rng, (lo, hi): (f64, f64)) -> f64 {
    lo + (hi - lo) * rng.unit()
}

fn pick<T: Copy>(rng: &mut Rng, items: &[T]) -> T {
    items[((rng.unit() * items.len() as f64) as usize).min(items.len() - 1)]
}

fn draw_table(rng: &mut Rng) -> Surface {
    let (name, rgb) = pick(rng, &TABLE_COLOURS);
    let rgb = jitter(rng, rgb, TABLE_JITTER);
    let texture = (rng.unit() < TABLE_MAT_FRACTION).then_some("mat");
    Surface { name, texture, rgb }
}

fn draw_floor(rng: &mut Rng) -> Surface {
    let name = pick(rng, &FLOOR_TEXTURES);
    let grey = within(rng, FLOOR_GREY);
    let rgb = jitter(rng, [grey; 3], FLOOR_HUE);
    Surface {
        name,
        texture: Some(name),
        rgb,
    }
}

fn draw_light(rng: &mut Rng) -> Lighting {
    Lighting {
        tilt_rad: rng.unit() * LIGHT_MAX_TILT_RAD,
        azimuth_rad: rng.unit() * 2.0 * PI,
        intensity: within(rng, LIGHT_DIFFUSE),
        warmth: rng.symmetric(1.0),
        ambient: within(rng, LIGHT_AMBIENT),
    }
}

fn draw_distractors(rng: &mut Rng, workspace: &Workspace) -> Vec<Distractor> {
    let mut placed = Vec::new();
    // Always draw the coin and the count, so a scene without room uses the stream alike.
    let wanted = rng.unit() < DISTRACTOR_EPISODE_FRACTION;
    let count = 1 + (rng.unit() * MAX_DISTRACTORS as f64) as usize;
    if !wanted {
        return placed;
    }
    for _ in 0..count.min(workspace.max_distractors) {
        let shape = Shape::draw(rng);
        let rgb = [rng.unit(), rng.unit(), rng.unit()].map(|c| 0.1 + 0.85 * c);
        let yaw_rad = rng.symmetric(PI);
        let r = shape.footprint_radius();
        let spot = (0..PLACE_TRIES)
            .map(|_| [within(rng, PLACE_X), within(rng, PLACE_Y)])
            .find(|&xy| workspace.admits(xy, r, &placed));
        if let Some(xy) = spot {
            placed.push(Distractor {
                shape,
                rgb,
                xy,
                yaw_rad,
            });
        }
    }
    placed
}

/// An axis-aligned rectangle on the table top.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rect {
    min: [f64; 2],
    max: [f64; 2],
}

impl Rect {
    fn distance(&self, p: [f64; 2]) -> f64 {
        let dx = (self.min[0] - p[0]).max(p[0] - self.max[0]).max(0.0);
        let dy = (self.min[1] - p[1]).max(p[1] - self.max[1]).max(0.0);
        dx.hypot(dy)
    }
}

/// A segment on the table top with a half-width (a capsule seen from above).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Corridor {
    from: [f64; 2],
    to: [f64; 2],
    half_width: f64,
}

impl Corridor {
    /// Distance from `p` to the corridor's edge (negative inside).
    fn distance(&self, p: [f64; 2]) -> f64 {
        let d = [self.to[0] - self.from[0], self.to[1] - self.from[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let v = [p[0] - self.from[0], p[1] - self.from[1]];
        let t = if len2 > 0.0 {
            ((v[0] * d[0] + v[1] * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (v[0] - t * d[0]).hypot(v[1] - t * d[1]) - self.half_width
    }
}

/// The room a scene leaves for distractors: where its task objects and fixtures may be (at any
/// pose the reset draws), the corridors the hand sweeps from its start to each task object, the
/// robot's base, and how many more free bodies its `qpos` can hold.
#[derive(Debug, Clone, PartialEq)]
pub struct Workspace {
    task_areas: Vec<Rect>,
    corridors: Vec<Corridor>,
    pub max_distractors: usize,
}

impl Workspace {
    /// Measures the room in `scene`'s model without distractors (`plain`). Scenes without task
    /// objects (arm, table) get no distractors: they serve the benchmarks and controller tests.
    pub fn of(scene: Scene, plain: &MjModel) -> Result<Self, SceneError> {
        let mut room = Workspace {
            task_areas: Vec::new(),
            corridors: Vec::new(),
            max_distractors: 0,
        };
        if scene.objects().is_empty() {
            return Ok(room);
        }
        let room_in_qpos = station_msgs::MAX_QPOS.saturating_sub(plain.ffi().nq as usize);
        room.max_distractors = MAX_DISTRACTORS.min(room_in_qpos / FREE_QPOS);
        let palm = start_palm_xy(scene, plain)?;
        let body_of = |kind, name: &str| {
            let id = lookup(scene, plain, kind, name)?;
            Ok::<usize, SceneError>(match kind {
                MjtObjBase::mjOBJ_JOINT => plain.jnt_bodyid()[id] as usize,
                _ => id,
            })
        };
        let (dx, dy, _) = scene.object_noise();
        for name in scene.objects() {
            let b = body_of(MjtObjBase::mjOBJ_JOINT, name)?;
            room.task_areas.push(area(plain, b, [dx, dy]));
            let p = plain.body_pos()[b];
            room.corridors.push(Corridor {
                from: palm,
                to: [p[0], p[1]],
                half_width: REACH_HALF_WIDTH_M,
            });
        }
        for name in scene.fixtures() {
            let b = body_of(MjtObjBase::mjOBJ_BODY, name)?;
            room.task_areas.push(area(plain, b, FIXTURE_NOISE_M));
        }
        // The arm from its base out to the palm.
        room.corridors.push(Corridor {
            from: [0.0, 0.0],
            to: palm,
            half_width: REACH_HALF_WIDTH_M,
        });
        room.corridors.push(Corridor {
            from: [0.0, 0.0],
            to: [0.0, 0.0],
            half_width: BASE_KEEP_OUT_M,
        });
        Ok(room)
    }

    /// Whether a distractor of footprint radius `r` may stand at `xy`, clear of everything.
    fn admits(&self, xy: [f64; 2], r: f64, placed: &[Distractor]) -> bool {
        let clear = r + CLEARANCE_M;
        xy[0].hypot(xy[1]) + r <= PLACE_MAX_RADIUS_M
            && self.task_areas.iter().all(|a| a.distance(xy) > clear)
            && self.corridors.iter().all(|c| c.distance(xy) > clear)
            && placed.iter().all(|d| {
                (d.xy[0] - xy[0]).hypot(d.xy[1] - xy[1]) > clear + d.shape.footprint_radius()
            })
    }
}

fn lookup(scene: Scene, m: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, SceneError> {
    m.name_to_id(kind, name).ok_or_else(|| SceneError::Model {
        scene: scene.name(),
        message: format!("no {kind:?} named {name:?}"),
    })
}

/// Where body `b` may be on the table: its nominal xy +- the reset's `noise`, grown by the
/// radius of its geoms' bounding spheres (so any yaw is covered).
fn area(m: &MjModel, b: usize, noise: [f64; 2]) -> Rect {
    let reach = (0..m.ffi().ngeom as usize)
        .filter(|&g| m.geom_bodyid()[g] as usize == b)
        .map(|g| {
            let p = m.geom_pos()[g];
            p[0].hypot(p[1]) + m.geom_rbound()[g]
        })
        .fold(0.0, f64::max);
    let c = m.body_pos()[b];
    Rect {
        min: [c[0] - noise[0] - reach, c[1] - noise[1] - reach],
        max: [c[0] + noise[0] + reach, c[1] + noise[1] + reach],
    }
}

/// The palm's xy at the ready pose (the start pose before its noise).
fn start_palm_xy(scene: Scene, m: &MjModel) -> Result<[f64; 2], SceneError> {
    let mut data = MjData::new(m);
    for (i, name) in crate::model::ARM_JOINT_NAMES.iter().enumerate() {
        let j = lookup(scene, m, MjtObjBase::mjOBJ_JOINT, name)?;
        data.qpos_mut()[m.jnt_qposadr()[j] as usize] = ARM_READY_Q[i];
    }
    data.kinematics();
    let s = lookup(scene, m, MjtObjBase::mjOBJ_SITE, "palm_center")?;
    let p = data.site_xpos()[s];
    Ok([p[0], p[1]])
}

impl fmt::Display for Surface {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [r, g, b] = self.rgb;
        write!(f, "{} ({r:.2} {g:.2} {b:.2})", self.name)?;
        if let Some(t) = self.texture.filter(|t| *t != self.name) {
            write!(f, " {t}")?;
        }
        Ok(())
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let cm = |m: f64| m * 100.0;
        match *self {
            Shape::Box { half: [x, y, z] } => write!(
                f,
                "box {:.0}x{:.0}x{:.0} cm",
                cm(2.0 * x),
                cm(2.0 * y),
                cm(2.0 * z)
            ),
            Shape::Cylinder {
                radius,
                half_height,
            } => write!(
                f,
                "cylinder d {:.0} h {:.0} cm",
                cm(2.0 * radius),
                cm(2.0 * half_height)
            ),
            Shape::Sphere { radius } => write!(f, "sphere d {:.0} cm", cm(2.0 * radius)),
        }
    }
}

/// One line: what a person reading the log needs to tell configs apart.
impl fmt::Display for TaskConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.light;
        write!(
            f,
            "table {}, floor {}, light tilt {:.0} deg azimuth {:.0} deg intensity {:.2} warmth \
             {:+.2} ambient {:.2}, ",
            self.table,
            self.floor,
            l.tilt_rad.to_degrees(),
            l.azimuth_rad.to_degrees(),
            l.intensity,
            l.warmth,
            l.ambient
        )?;
        if self.distractors.is_empty() {
            return write!(f, "no distractors");
        }
        write!(f, "{} distractors:", self.distractors.len())?;
        for d in &self.distractors {
            let [r, g, b] = d.rgb;
            write!(
                f,
                " [{} ({r:.2} {g:.2} {b:.2}) at ({:.2}, {:.2})]",
                d.shape, d.xy[0], d.xy[1]
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corridors_and_rects_measure_distance() {
        let c = Corridor {
            from: [0.0, 0.0],
            to: [1.0, 0.0],
            half_width: 0.1,
        };
        assert!((c.distance([0.5, 0.3]) - 0.2).abs() < 1e-12);
        assert!((c.distance([2.0, 0.0]) - 0.9).abs() < 1e-12);
        assert!(c.distance([0.5, 0.0]) < 0.0);
        let r = Rect {
            min: [0.0, 0.0],
            max: [1.0, 1.0],
        };
        assert_eq!(r.distance([0.5, 0.5]), 0.0);
        assert!((r.distance([1.3, 1.4]) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn the_plain_config_is_the_old_look() {
        let x = TaskConfig::plain().mjcf();
        assert!(
            x.contains("<material name=\"table\" rgba=\"0.55 0.42 0.3 1\"/>"),
            "{x}"
        );
        assert!(x.contains("pos=\"0.4 0 1.8\" dir=\"0 0 -1\""), "{x}");
        assert!(!x.contains("<body"), "{x}");
    }
}
