//! Links MuJoCo from `.deps/` (filled by `tools/setup.sh`) and bakes in an rpath, so that
//! `cargo build` / `cargo test` work with no environment set by hand.
use std::path::PathBuf;

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rustc-env=ASAC_TARGET={}", std::env::var("TARGET").unwrap_or_default());
    let dir = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".deps/mujoco/lib"));
    println!("cargo::rerun-if-changed={}", dir.join("libmujoco.so").display());
    if !dir.join("libmujoco.so").is_file() {
        println!(
            "cargo::error=MuJoCo 3.17.0 was not found in {}: run tools/setup.sh first (it fetches it from PyPI into .deps/)",
            dir.display()
        );
        return;
    }
    // Absolute rpath for binaries run in place, $ORIGIN-relative ones for a copied tree
    // (target/<profile>/asac-gpu and target/<profile>/deps/*).
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
    println!("cargo::rustc-link-arg=-Wl,-rpath,$ORIGIN/../../.deps/mujoco/lib");
    println!("cargo::rustc-link-arg=-Wl,-rpath,$ORIGIN/../../../.deps/mujoco/lib");
}
