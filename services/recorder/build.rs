//! The recorder draws a sim episode's task config through MuJoCo (sim-scene).

fn main() {
    mujoco_rpath::bake("recorder", mujoco_rpath::Targets::All);
}
