//! The Python reference checks as part of `cargo test`: runs
//! `.deps/venv/bin/python -m pytest tests/python -q` from the repository root and fails when it
//! fails. Those checks (see README, "Python bridge") compare the `asac_gpu` Python module — the
//! pyo3 bridge in `tools/pybridge`, built by `tools/setup.sh` — against Gymnasium, the `mujoco`
//! package, MJX and a JAX implementation of the learner's losses.
//!
//! A missing venv, a missing or stale module (its Rust sources changed since the last build) or
//! missing test packages fail this test with a message naming `tools/setup.sh`, as a missing
//! parity fixture fails `tests/env_parity.rs`.

use std::path::Path;
use std::process::Command;

#[test]
fn python_reference_checks() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let py = root.join(".deps/venv/bin/python");
    assert!(
        py.is_file(),
        "the reference venv {} is missing: run tools/setup.sh (without --no-venv); it installs the venv, \
         the test packages and builds the asac_gpu module",
        py.display()
    );
    let fresh = Command::new("bash")
        .arg(root.join("tools/pybridge/build.sh"))
        .arg("--check")
        .current_dir(root)
        .status()
        .expect("running tools/pybridge/build.sh --check");
    assert!(
        fresh.success(),
        "the asac_gpu Python module in .deps/venv is missing or older than its sources: run tools/setup.sh \
         (it rebuilds tools/pybridge with maturin)"
    );
    let deps = Command::new(&py)
        .args(["-c", "import pytest, jax, mujoco.mjx, gymnasium, asac_gpu"])
        .current_dir(root)
        .status()
        .expect("running the venv's python");
    assert!(deps.success(), "pytest / jax / mujoco-mjx are missing from .deps/venv: run tools/setup.sh");
    let status = Command::new(&py)
        .args(["-m", "pytest", "tests/python", "-q"])
        .current_dir(root)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .status()
        .expect("running pytest");
    assert!(
        status.success(),
        "the Python reference checks failed (pytest exit status {:?}; 5 means no test ran); rerun them with \
         `.deps/venv/bin/python -m pytest tests/python -q` from {}",
        status.code(),
        root.display()
    );
}
