//! Bakes an rpath to the libmujoco folder into every binary and test of this crate (source "sim"
//! renders through MuJoCo), so nothing needs LD_LIBRARY_PATH. The folder comes from
//! MUJOCO_DYNAMIC_LINK_DIR, which `.cargo/config.toml` sets (relative to the workspace) to where
//! `tools/setup.sh` puts the library. The same as services/sim/build.rs.

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    match std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        Ok(dir) => {
            let dir = std::path::Path::new(&dir);
            if !dir.join("libmujoco.so").exists() {
                println!(
                    "cargo::warning=MUJOCO_DYNAMIC_LINK_DIR={} holds no libmujoco.so: run tools/setup.sh",
                    dir.display()
                );
            }
            println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
        }
        Err(_) => println!(
            "cargo::warning=MUJOCO_DYNAMIC_LINK_DIR is not set (see .cargo/config.toml): the camera binary will need LD_LIBRARY_PATH"
        ),
    }
}
