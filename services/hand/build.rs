//! The in-process tests link the sim (MuJoCo): bake an rpath to the libmujoco folder into this
//! crate's targets, as `services/sim/build.rs` does, so no LD_LIBRARY_PATH is needed.

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
