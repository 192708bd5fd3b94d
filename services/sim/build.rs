//! The sim is MuJoCo (its models live in `sim-scene`).

fn main() {
    mujoco_rpath::bake("sim", mujoco_rpath::Targets::All);
}
