//! The tests of this crate run the MuJoCo sim in-process (dev-dependency `sim`), so their
//! executables need libmujoco at run time: bake an rpath to its folder, as `services/sim/build.rs`
//! does for the sim's own binaries (MUJOCO_DYNAMIC_LINK_DIR comes from `.cargo/config.toml`).

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg-tests=-Wl,-rpath,{dir}");
    }
}
