//! The scenes are MuJoCo models read at build time (`include_str!`): rebuild when one changes.

fn main() {
    for model in std::fs::read_dir("models")
        .expect("shared/sim-scene/models exists")
        .flatten()
    {
        println!("cargo::rerun-if-changed={}", model.path().display());
    }
    mujoco_rpath::bake("sim-scene", mujoco_rpath::Targets::All);
}
