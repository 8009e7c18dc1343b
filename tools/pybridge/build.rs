//! Bakes rpaths to `.deps/mujoco/lib` (filled by `tools/setup.sh`) into the extension module, so
//! that `import asac_gpu` finds `libmujoco.so.3.17.0` with no LD_LIBRARY_PATH. The main crate's
//! build.rs adds its rpaths only to its own binaries; a cdylib of another package needs its own.
use std::path::PathBuf;

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-changed=build.rs");
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| manifest.join("../../.deps/mujoco/lib"));
    let dir = dir.canonicalize().unwrap_or(dir);
    if !dir.join("libmujoco.so").is_file() {
        println!(
            "cargo::error=MuJoCo 3.17.0 was not found in {}: run tools/setup.sh first",
            dir.display()
        );
        return;
    }
    // Absolute, for the checkout it was built in; $ORIGIN-relative for a moved checkout
    // (`maturin develop` puts the module at tools/pybridge/python/asac_gpu/).
    println!("cargo::rustc-link-arg-cdylib=-Wl,-rpath,{}", dir.display());
    println!("cargo::rustc-link-arg-cdylib=-Wl,-rpath,$ORIGIN/../../../../.deps/mujoco/lib");
}
