//! The sim is MuJoCo. Its models are read at build time (`include_str!`): rebuild when one changes.

fn main() {
    for model in std::fs::read_dir("models")
        .expect("services/sim/models exists")
        .flatten()
    {
        println!("cargo::rerun-if-changed={}", model.path().display());
    }
    mujoco_rpath::bake("sim", mujoco_rpath::Targets::All);
}
