//! For build scripts of crates whose binaries or tests link libmujoco (the sim itself, the sim
//! camera source, and the controllers whose tests run the sim in-process): bake an rpath to the
//! libmujoco folder, so nothing needs LD_LIBRARY_PATH. The folder comes from
//! MUJOCO_DYNAMIC_LINK_DIR, which `.cargo/config.toml` sets (relative to the workspace) to where
//! `tools/setup.sh` puts the library.

/// Which of the crate's targets load libmujoco.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Targets {
    /// Binaries, tests, examples: the crate itself uses MuJoCo.
    All,
    /// Only the tests (the crate uses MuJoCo through a dev-dependency).
    Tests,
}

/// Prints the cargo directives for `targets` of `crate_name`; warns where the folder is unset or
/// holds no libmujoco.so, since the targets would then fail to start.
pub fn bake(crate_name: &str, targets: Targets) {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") else {
        println!(
            "cargo::warning=MUJOCO_DYNAMIC_LINK_DIR is not set (see .cargo/config.toml): {crate_name} will need LD_LIBRARY_PATH"
        );
        return;
    };
    let dir = std::path::Path::new(&dir);
    if !dir.join("libmujoco.so").exists() {
        println!(
            "cargo::warning=MUJOCO_DYNAMIC_LINK_DIR={} holds no libmujoco.so: run tools/setup.sh",
            dir.display()
        );
    }
    let directive = match targets {
        Targets::All => "rustc-link-arg",
        Targets::Tests => "rustc-link-arg-tests",
    };
    println!("cargo::{directive}=-Wl,-rpath,{}", dir.display());
}
