//! The expert's dry run steps the MuJoCo world in process.

fn main() {
    mujoco_rpath::bake("recipe", mujoco_rpath::Targets::All);
}
