//! The tests of this crate run the MuJoCo sim in-process (dev-dependency `sim`).

fn main() {
    mujoco_rpath::bake("arm", mujoco_rpath::Targets::Tests);
}
