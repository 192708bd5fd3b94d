//! What the task-scene tests share: the scene of a seed, and stepping it with the arm on its
//! brake until the sim judges the task. (Each test binary uses some of it.)
#![allow(dead_code)]

use sim::{Scene, World, WorldConfig};
use station_msgs::SimTaskOutcome;

pub fn bread(seed: u64) -> World {
    scene(Scene::Bread, seed)
}

pub fn scene(scene: Scene, seed: u64) -> World {
    World::new(WorldConfig { scene, seed }).expect("the scene loads")
}

/// Steps `w` for `seconds` (1 ms a step) and returns the sim's judgement then.
pub fn run(w: &mut World, seconds: f64) -> SimTaskOutcome {
    for _ in 0..(seconds * 1000.0) as usize {
        w.step().expect("the world steps");
    }
    let mut out = SimTaskOutcome::default();
    w.task_outcome(&mut out);
    out
}
