//! The task config drawn from the episode seed (sim::task): deterministic per seed, different
//! across seeds, distractors in about half the episodes and never touching the task objects or
//! the robot, and a renderer's copy of the world gets the very same model.

use mujoco_rs::prelude::*;
use sim::task::{DISTRACTOR_EPISODE_FRACTION, Distractor, Shape};
use sim::{Scene, SceneInstance, TaskConfig, World, WorldConfig, model};
use station_msgs::SimWorldState;

const TASK_SCENES: [Scene; 3] = [Scene::Bread, Scene::Bottles, Scene::Battery];

fn world(scene: Scene, seed: u64) -> World {
    World::new(WorldConfig { scene, seed }).expect("the scene loads")
}

/// The compiled model as MuJoCo saves it (every field, bit for bit).
fn model_bytes(m: &MjModel) -> Vec<u8> {
    let mut buf = vec![0u8; m.size()];
    m.save_to_buffer(&mut buf)
        .expect("the buffer has the model's size");
    buf
}

fn distractor_count(m: &MjModel) -> usize {
    (0..)
        .take_while(|&i| {
            m.name_to_id(MjtObjBase::mjOBJ_BODY, &Distractor::body_name(i))
                .is_some()
        })
        .count()
}

#[test]
fn the_same_seed_builds_the_same_config_and_a_bit_identical_model() {
    for scene in Scene::ALL {
        for seed in [0, 3, 42, 1_000_003] {
            let (m1, t1) = model::build(scene, seed).unwrap();
            let (m2, t2) = model::build(scene, seed).unwrap();
            assert_eq!(t1, t2, "{scene:?} seed {seed}");
            assert_eq!(m1.ffi().nbody, m2.ffi().nbody);
            assert_eq!(m1.geom_rgba(), m2.geom_rgba());
            assert_eq!(m1.mat_rgba(), m2.mat_rgba());
            assert_eq!(m1.light_dir(), m2.light_dir());
            assert_eq!(m1.light_diffuse(), m2.light_diffuse());
            assert_eq!(m1.light_ambient(), m2.light_ambient());
            assert!(
                model_bytes(&m1) == model_bytes(&m2),
                "{scene:?} seed {seed}: the saved models differ"
            );
            // And the world built from it starts in the same state.
            let (w1, w2) = (world(scene, seed), world(scene, seed));
            assert_eq!(w1.task_config(), &t1);
            assert_eq!(w1.data().qpos(), w2.data().qpos());
        }
    }
}

#[test]
fn different_seeds_give_different_configs() {
    let configs: Vec<TaskConfig> = (0..50)
        .map(|seed| model::build(Scene::Bread, seed).unwrap().1)
        .collect();
    for (i, a) in configs.iter().enumerate() {
        for (j, b) in configs.iter().enumerate().skip(i + 1) {
            assert_ne!(a.table.rgb, b.table.rgb, "seeds {i} and {j}: same table");
            assert_ne!(a.light, b.light, "seeds {i} and {j}: same lighting");
            assert_ne!(a.floor.rgb, b.floor.rgb, "seeds {i} and {j}: same floor");
        }
    }
    let names: std::collections::HashSet<_> = configs.iter().map(|c| c.table.name).collect();
    assert!(names.len() >= 6, "table colours used: {names:?}");
    // The model shows the config: the table's material has the drawn colour.
    let (m, t) = model::build(Scene::Bread, 7).unwrap();
    let mat = m.name_to_id(MjtObjBase::mjOBJ_MATERIAL, "table").unwrap();
    let rgba = m.mat_rgba()[mat];
    assert_eq!(rgba[..3], t.table.rgb.map(|c| c as f32));
    eprintln!("seed 7: {t}");
}

/// Geoms of the distractors of `w`'s model.
fn distractor_geoms(w: &World) -> Vec<usize> {
    let m = w.model();
    (0..distractor_count(m))
        .map(|i| {
            let name = format!("{}_geom", Distractor::body_name(i));
            m.name_to_id(MjtObjBase::mjOBJ_GEOM, &name).unwrap()
        })
        .collect()
}

#[test]
fn distractors_appear_in_about_half_the_episodes_and_touch_only_the_table() {
    for scene in TASK_SCENES {
        let mut with = 0;
        let mut total = 0;
        let mut most = 0;
        for seed in 0..200 {
            let w = world(scene, seed);
            let t = w.task_config();
            let m = w.model();
            assert_eq!(distractor_count(m), t.distractors.len());
            assert!(t.distractors.len() <= 3);
            most = most.max(t.distractors.len());
            with += usize::from(!t.distractors.is_empty());
            total += t.distractors.len();
            let table = m.name_to_id(MjtObjBase::mjOBJ_GEOM, "table_top").unwrap();
            let mine = distractor_geoms(&w);
            // After the reset's mj_forward: a distractor touches nothing but the table, and the
            // robot touches nothing at all.
            for c in &w.data().contact()[..w.data().ffi().ncon as usize] {
                let [a, b] = c.geom.map(|g| g as usize);
                for (g, other) in [(a, b), (b, a)] {
                    if mine.contains(&g) {
                        assert_eq!(other, table, "{scene:?} seed {seed}: distractor contact");
                    }
                    assert_ne!(
                        m.geom_contype()[g],
                        2,
                        "{scene:?} seed {seed}: robot contact"
                    );
                }
            }
            // By geometry too: clear of every task object and fixture by the sum of their radii.
            for d in &t.distractors {
                for body in task_bodies(scene) {
                    let p = w.body_pos(body).unwrap();
                    let gap = (p[0] - d.xy[0]).hypot(p[1] - d.xy[1])
                        - d.shape.footprint_radius()
                        - footprint(&w, body);
                    assert!(
                        gap > 0.0,
                        "{scene:?} seed {seed}: {body} {gap:.3} m from {d:?}"
                    );
                }
            }
        }
        // Every scene has room for the most distractors, in its table area and in SimWorldState.
        assert_eq!(
            most, 3,
            "{scene:?}: never more than {most} distractors in 200 seeds"
        );
        let fraction = with as f64 / 200.0;
        eprintln!(
            "{scene:?}: distractors in {with} of 200 episodes ({:.0} %), {total} in all",
            100.0 * fraction
        );
        assert!(
            (0.3..=0.7).contains(&fraction),
            "{scene:?}: distractors in {:.0} % of the episodes (paper: about {:.0} %)",
            100.0 * fraction,
            100.0 * DISTRACTOR_EPISODE_FRACTION
        );
    }
}

fn task_bodies(scene: Scene) -> &'static [&'static str] {
    match scene {
        Scene::Bread => &["bread", "basket"],
        Scene::Bottles => &["bottle", "rack"],
        Scene::Battery => &["battery", "holder"],
        Scene::Arm | Scene::Table => &[],
    }
}

/// Radius around body `name`'s xy that holds its geoms' bounding spheres.
fn footprint(w: &World, name: &str) -> f64 {
    let m = w.model();
    let b = m.name_to_id(MjtObjBase::mjOBJ_BODY, name).unwrap();
    (0..m.ffi().ngeom as usize)
        .filter(|&g| m.geom_bodyid()[g] as usize == b)
        .map(|g| m.geom_pos()[g][0].hypot(m.geom_pos()[g][1]) + m.geom_rbound()[g])
        .fold(0.0, f64::max)
}

#[test]
fn scenes_without_task_objects_get_no_distractors() {
    for scene in [Scene::Arm, Scene::Table] {
        for seed in 0..40 {
            assert!(world(scene, seed).task_config().distractors.is_empty());
        }
    }
}

#[test]
fn distractors_rest_where_they_were_put() {
    // A seed with a ball, if the first 200 have one (a ball is the shape that could roll away).
    let seed = (0..200)
        .find(|&s| {
            model::build(Scene::Bread, s)
                .unwrap()
                .1
                .distractors
                .iter()
                .any(|d| matches!(d.shape, Shape::Sphere { .. }))
        })
        .expect("a ball among 200 seeds");
    let mut w = world(Scene::Bread, seed);
    let names: Vec<String> = (0..w.task_config().distractors.len())
        .map(Distractor::body_name)
        .collect();
    let start: Vec<[f64; 3]> = names.iter().map(|n| w.body_pos(n).unwrap()).collect();
    for _ in 0..1000 {
        w.step().unwrap();
    }
    for (n, p0) in names.iter().zip(&start) {
        let p = w.body_pos(n).unwrap();
        let moved =
            ((p[0] - p0[0]).powi(2) + (p[1] - p0[1]).powi(2) + (p[2] - p0[2]).powi(2)).sqrt();
        assert!(moved < 0.005, "seed {seed}: {n} moved {moved:.4} m in 1 s");
    }
}

#[test]
fn a_renderers_copy_takes_the_sims_seed_with_its_distractors() {
    let seed = (0..50)
        .find(|&s| model::build(Scene::Bread, s).unwrap().1.distractors.len() >= 2)
        .expect("two distractors among 50 seeds");
    let mut sim = world(Scene::Bread, seed);
    for _ in 0..30 {
        sim.step().unwrap();
    }
    let mut s = SimWorldState::default();
    sim.world_state(&mut s);
    // Built for another seed (no distractors): another nq until it takes the sim's seed.
    let other = (0..50)
        .find(|&o| {
            model::build(Scene::Bread, o)
                .unwrap()
                .1
                .distractors
                .is_empty()
        })
        .unwrap();
    // A renderer's copy (the sim cameras pose a `SceneInstance`).
    let mut copy = SceneInstance::new(WorldConfig {
        scene: Scene::Bread,
        seed: other,
    })
    .unwrap();
    assert_ne!(copy.data().qpos().len(), s.nq as usize);
    copy.pose_from(&s).unwrap();
    assert_eq!(copy.task_config(), sim.task_config());
    assert!(model_bytes(copy.model()) == model_bytes(sim.model()));
    sim.data_mut().kinematics();
    for body in [
        "bread",
        "basket",
        "distractor_0",
        "distractor_1",
        "hand_mount",
    ] {
        assert_eq!(sim.body_pos(body), copy.body_pos(body), "{body}");
    }
}

/// The protocol's "change the task config about every 100 episodes": the episodes of one config
/// id share table, floor and light, and draw their own distractors and start; another id is
/// another config; a plain seed stays its own config.
#[test]
fn episodes_of_one_config_share_its_look_and_not_their_distractors() {
    use sim::task::{config_of, episode_seed};
    let look = |t: &TaskConfig| (t.table.clone(), t.floor.clone(), t.light.clone());
    let configs: Vec<TaskConfig> = (0..12)
        .map(|e| model::build(Scene::Bread, episode_seed(7, e)).unwrap().1)
        .collect();
    assert!(configs.iter().all(|c| look(c) == look(&configs[0])));
    let distractors: std::collections::BTreeSet<String> = configs
        .iter()
        .map(|c| format!("{:?}", c.distractors))
        .collect();
    assert!(distractors.len() > 3, "{distractors:?}");
    let other = model::build(Scene::Bread, episode_seed(8, 0)).unwrap().1;
    assert_ne!(look(&other), look(&configs[0]));
    assert_eq!(config_of(episode_seed(7, 3)), Some(7));
    assert_eq!(config_of(3), None);
    // Start poses are the episode's own.
    let q = |s| {
        let w = world(Scene::Bread, s);
        w.arm_q()
    };
    assert_ne!(q(episode_seed(7, 0)), q(episode_seed(7, 1)));
}
