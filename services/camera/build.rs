//! Source "sim" renders through MuJoCo.

fn main() {
    mujoco_rpath::bake("camera", mujoco_rpath::Targets::All);
}
