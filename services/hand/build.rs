//! The tests of this crate run the MuJoCo sim in-process (dev-dependency `sim`).

fn main() {
    mujoco_rpath::bake("hand", mujoco_rpath::Targets::Tests);
}
