//! `asac_gpu._native`: the compiled half of the Python package `asac_gpu` (the Python half,
//! `python/asac_gpu/__init__.py`, builds the Gymnasium-facing classes on top of it).
//!
//! * [`env::Pool`]: the native [`asac_gpu::envs::pool::EnvPool`] (same-step auto-reset) with
//!   float64 NumPy slabs out and float32 / float64 actions in.
//! * [`learner::NativeLearner`]: a [`asac_gpu::learner::Learner`] on the CPU or wgpu backend,
//!   loaded from and exported to named float32 arrays, running one gradient step on a given
//!   replay and reporting the minibatch, the noise, the losses and the gradients.
//!
//! Boundary rules: every entry point validates its input and raises `ValueError` /
//! `IndexError` with a message naming the argument; a Rust panic is caught here (never unwinds
//! into CPython) and raised as `RuntimeError`, and the object it happened in is marked broken
//! so that later calls raise instead of reading a half-updated state.

mod env;
mod learner;

use std::panic::{AssertUnwindSafe, catch_unwind};

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

/// An input error of the bridge (raised as `ValueError`).
pub(crate) enum BridgeError {
    Value(String),
}

impl From<BridgeError> for PyErr {
    fn from(e: BridgeError) -> PyErr {
        match e {
            BridgeError::Value(m) => PyValueError::new_err(m),
        }
    }
}

pub(crate) fn value_err<T>(msg: impl Into<String>) -> PyResult<T> {
    Err(BridgeError::Value(msg.into()).into())
}

/// An `anyhow` error from the crate, as `ValueError` (they are all input errors: unknown id,
/// wrong sizes, non-finite values, mismatching checkpoints).
pub(crate) fn as_value(e: anyhow::Error) -> PyErr {
    BridgeError::Value(format!("{e:#}")).into()
}

/// Run `f`, turning a panic into `RuntimeError` and setting `*broken`.
pub(crate) fn guarded<T>(broken: &mut bool, what: &str, f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    if *broken {
        return Err(PyRuntimeError::new_err(format!(
            "this {what} hit an internal error earlier and its state is undefined; create a new one"
        )));
    }
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            *broken = true;
            let msg = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            Err(PyRuntimeError::new_err(format!("internal error in asac_gpu ({what}): {msg}")))
        }
    }
}

/// Run `f` (no object state involved), turning a panic into `RuntimeError`.
pub(crate) fn guarded_fn<T>(what: &str, f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    let mut broken = false;
    guarded(&mut broken, what, f)
}

/// The registered tasks: a list of dicts (id, obs_dim, act_dim, frame_skip, xml).
#[pyfunction]
fn tasks(py: Python<'_>) -> PyResult<Vec<Bound<'_, pyo3::types::PyDict>>> {
    let mut out = vec![];
    for t in asac_gpu::envs::REGISTRY {
        let s = t.spec();
        let d = pyo3::types::PyDict::new(py);
        d.set_item("id", s.id)?;
        d.set_item("obs_dim", s.obs_dim)?;
        d.set_item("act_dim", s.act_dim)?;
        d.set_item("frame_skip", s.frame_skip)?;
        d.set_item("xml", s.xml)?;
        out.push(d);
    }
    Ok(out)
}

/// The Gymnasium MJCF assets directory the envs load from (as `Assets::resolve` finds it).
#[pyfunction]
fn assets_dir() -> PyResult<String> {
    guarded_fn("assets_dir", || {
        let a = asac_gpu::envs::assets::Assets::resolve(None).map_err(as_value)?;
        let dir = a.dir.canonicalize().unwrap_or(a.dir);
        Ok(dir.display().to_string())
    })
}

/// Panics inside the bridge's panic guard (for the test that a Rust panic becomes a Python
/// `RuntimeError` instead of taking the interpreter down).
#[pyfunction]
fn _panic_for_tests(msg: &str) -> PyResult<()> {
    guarded_fn("_panic_for_tests", || panic!("{msg}"))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<env::Pool>()?;
    m.add_class::<learner::NativeLearner>()?;
    m.add_function(wrap_pyfunction!(tasks, m)?)?;
    m.add_function(wrap_pyfunction!(assets_dir, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_tests, m)?)?;
    m.add_function(wrap_pyfunction!(learner::minibatch_indices, m)?)?;
    m.add_function(wrap_pyfunction!(learner::update_noise, m)?)?;
    m.add("MAX_EPISODE_STEPS", asac_gpu::envs::MAX_EPISODE_STEPS)?;
    Ok(())
}
