//! `_native.Learner`: the crate's [`Learner`] on the CPU or the wgpu backend, for reference
//! checks of one gradient step.
//!
//! State in and out is [`Learner::state_tensors`] / [`Learner::load_state`] (named float32
//! arrays in PyTorch naming, plus the scalar part as JSON); gradients are
//! [`Learner::grad_tensors`]. `gradient_step` runs exactly the training code path: the given
//! transitions become a replay buffer of that many rows on the learner's backend, and
//! `Learner::update(&replay, 1)` samples the minibatch and the reparameterisation noise from the
//! counter-based RNG at `(seed, step)`. Both are pure functions (`backend::draws`), so the step
//! reports them (`indices`, `eps`, `eps2`) and a reference implementation can recompute the step
//! from exactly the same batch and noise. No hook in the learner is needed.

use asac_gpu::backend::wgpu::{WgpuBackend, WgpuOptions};
use asac_gpu::backend::{Backend, CpuBackend, draws};
use asac_gpu::learner::{Learner, LearnerConfig, LearnerScalars, Replay, Tensor, Variant};
use asac_gpu::rng::streams;
use numpy::prelude::*;
use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArrayDyn};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::{as_value, guarded, guarded_fn, value_err};

/// Size guards (an allocation failure aborts the process, so refuse absurd sizes up front).
const MAX_DIM: usize = 1 << 16;
const MAX_PARAMS: usize = 100_000_000;
const MAX_ROWS: usize = 1 << 24;

enum AnyLearner {
    Cpu(Learner<CpuBackend>),
    Gpu(Learner<WgpuBackend>),
}

macro_rules! with_l {
    ($any:expr, $l:ident => $body:expr) => {
        match $any {
            AnyLearner::Cpu($l) => $body,
            AnyLearner::Gpu($l) => $body,
        }
    };
}

/// One learner (see the module docs). Use `asac_gpu.Learner`, which wraps it.
#[pyclass(module = "asac_gpu._native", name = "Learner", unsendable)]
pub struct NativeLearner {
    l: AnyLearner,
    broken: bool,
    backend: String,
}

fn tensors_to_dict<'py>(py: Python<'py>, ts: Vec<Tensor>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, data, shape) in ts {
        let a = PyArray1::from_vec(py, data).reshape(shape)?;
        d.set_item(name, a)?;
    }
    Ok(d)
}

fn check_sizes(cfg: &LearnerConfig, obs_dim: usize, act_dim: usize) -> PyResult<()> {
    if !(1..=MAX_DIM).contains(&obs_dim) || !(1..=MAX_DIM).contains(&act_dim) {
        return value_err(format!("obs_dim and act_dim must be in 1..={MAX_DIM}, got {obs_dim} and {act_dim}"));
    }
    if cfg.hidden.iter().any(|&h| h > MAX_DIM) || cfg.batch_size > MAX_ROWS || cfg.k > 4096 {
        return value_err(format!(
            "config too large for the bridge: hidden widths ≤ {MAX_DIM}, batch_size ≤ {MAX_ROWS}, k ≤ 4096"
        ));
    }
    let mut sizes = vec![obs_dim + act_dim];
    sizes.extend(&cfg.hidden);
    sizes.push(2 * act_dim);
    let per_net: usize = sizes.windows(2).map(|w| (w[0] + 1) * w[1]).sum();
    if per_net.saturating_mul(4 * (cfg.k + 3)) > MAX_PARAMS {
        return value_err(format!("config too large for the bridge (> {MAX_PARAMS} parameters in all)"));
    }
    Ok(())
}

/// One gradient step on a replay holding exactly the given rows.
fn run_step<B: Backend>(
    l: &mut Learner<B>,
    obs: &[f32],
    act: &[f32],
    rew: &[f32],
    next_obs: &[f32],
    term: &[bool],
) {
    let rows = rew.len();
    let replay = {
        let b = l.backend();
        let mut r = Replay::new(b, rows, l.obs_dim(), l.act_dim());
        r.push(b, obs, act, rew, next_obs, term);
        r
    };
    l.update(&replay, 1);
}

fn vec2(a: &PyReadonlyArray2<'_, f32>, what: &str, rows: usize, cols: usize) -> PyResult<Vec<f32>> {
    if a.shape() != [rows, cols] {
        return value_err(format!("{what} must have shape ({rows}, {cols}), got {:?}", a.shape()));
    }
    let v: Vec<f32> = a.as_array().iter().copied().collect();
    if let Some(k) = v.iter().position(|x| !x.is_finite()) {
        return value_err(format!("{what}[{}, {}] is not finite", k / cols, k % cols));
    }
    Ok(v)
}

#[pymethods]
impl NativeLearner {
    /// `Learner(config_json, obs_dim, act_dim, seed, backend)`: a freshly initialised learner
    /// (`LearnerConfig` as JSON: missing fields take the defaults, unknown ones are an error);
    /// `backend` is `"cpu"` or `"wgpu"`.
    #[new]
    fn new(config_json: &str, obs_dim: usize, act_dim: usize, seed: u64, backend: &str) -> PyResult<Self> {
        guarded_fn("Learner()", || {
            let cfg: LearnerConfig = serde_json::from_str(config_json)
                .map_err(|e| crate::BridgeError::Value(format!("invalid learner config: {e}")))?;
            cfg.validate().map_err(as_value)?;
            check_sizes(&cfg, obs_dim, act_dim)?;
            let (l, name) = match backend {
                "cpu" => {
                    let b = CpuBackend::new();
                    let name = b.name();
                    (AnyLearner::Cpu(Learner::new(b, cfg, obs_dim, act_dim, seed).map_err(as_value)?), name)
                }
                "wgpu" => {
                    let b = WgpuBackend::open(&asac_gpu::gpu::GpuOptions::default(), WgpuOptions::default())
                        .map_err(|e| PyRuntimeError::new_err(format!("the wgpu backend is unavailable: {e}")))?;
                    let name = b.name();
                    (AnyLearner::Gpu(Learner::new(b, cfg, obs_dim, act_dim, seed).map_err(as_value)?), name)
                }
                other => return value_err(format!("backend must be 'cpu' or 'wgpu', got '{other}'")),
            };
            Ok(NativeLearner { l, broken: false, backend: name })
        })
    }

    /// The whole state: `(tensors, scalars_json)`, tensors a dict name → float32 array
    /// (`Learner::state_tensors`), scalars the JSON of `LearnerScalars` (config, dims, seed,
    /// step, act_calls, snapshot_head, snapshot_len).
    fn state<'py>(&mut self, py: Python<'py>) -> PyResult<(Bound<'py, PyDict>, String)> {
        let l = &self.l;
        guarded(&mut self.broken, "Learner", || {
            let (ts, sc) = with_l!(l, l => (l.state_tensors(), l.state_scalars()));
            let js = serde_json::to_string(&sc).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
            Ok((tensors_to_dict(py, ts)?, js))
        })
    }

    /// Restore a state given as `state()` returns it (every tensor float32 with the exported
    /// shape; the scalars' config must equal this learner's). On error nothing changes.
    fn load_state(&mut self, tensors: &Bound<'_, PyDict>, scalars_json: &str) -> PyResult<()> {
        let mut ts: Vec<Tensor> = Vec::with_capacity(tensors.len());
        for (k, v) in tensors.iter() {
            let name: String = k.extract().map_err(|_| crate::BridgeError::Value("tensor names must be str".into()))?;
            let arr: PyReadonlyArrayDyn<'_, f32> = v.extract().map_err(|_| {
                crate::BridgeError::Value(format!("tensor '{name}' must be a float32 numpy array"))
            })?;
            let data: Vec<f32> = arr.as_array().iter().copied().collect();
            ts.push((name, data, arr.shape().to_vec()));
        }
        let sc: LearnerScalars = serde_json::from_str(scalars_json)
            .map_err(|e| crate::BridgeError::Value(format!("invalid learner scalars: {e}")))?;
        let l = &mut self.l;
        guarded(&mut self.broken, "Learner", || with_l!(l, l => l.load_state(&ts, &sc)).map_err(as_value))
    }

    /// The gradients of the last step (`Learner::grad_tensors`), dict name → float32 array.
    fn grads<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let l = &self.l;
        guarded(&mut self.broken, "Learner", || tensors_to_dict(py, with_l!(l, l => l.grad_tensors())))
    }

    /// `Learner::metrics()` of the last step, as JSON.
    fn metrics(&mut self) -> PyResult<String> {
        let l = &self.l;
        guarded(&mut self.broken, "Learner", || {
            let m = with_l!(l, l => l.metrics());
            serde_json::to_string(&m).map_err(|e| PyRuntimeError::new_err(e.to_string()))
        })
    }

    /// One gradient step (`Learner::update(&replay, 1)`) on a replay buffer holding exactly these
    /// `L` transitions (float32 `obs (L, O)`, `act (L, A)`, `rew (L,)`, `next_obs (L, O)`, bool
    /// `terminated (L,)`). Returns a dict: `step` (the step's number t, = steps before it),
    /// `indices` (uint32 `(batch,)`, the replay rows of the minibatch), `eps` (float32
    /// `(batch, A)`, noise slot 0 of ã ~ π(·|s)), `eps2` (slot 1 of a' ~ π(·|s'), SAC-v2; None for
    /// SAC-v1). The new state is `state()`, the losses `metrics()`, the gradients `grads()`.
    fn gradient_step<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        act: PyReadonlyArray2<'py, f32>,
        rew: PyReadonlyArray1<'py, f32>,
        next_obs: PyReadonlyArray2<'py, f32>,
        terminated: PyReadonlyArray1<'py, bool>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (o, a, cfg, seed, step) = with_l!(&self.l, l => (l.obs_dim(), l.act_dim(), l.config().clone(), l.seed(), l.steps()));
        let rows = rew.shape()[0];
        if rows == 0 || rows > MAX_ROWS {
            return value_err(format!("the replay must hold 1..={MAX_ROWS} transitions, got {rows}"));
        }
        let obs = vec2(&obs, "obs", rows, o)?;
        let act = vec2(&act, "act", rows, a)?;
        let next_obs = vec2(&next_obs, "next_obs", rows, o)?;
        let rew: Vec<f32> = rew.as_array().iter().copied().collect();
        if let Some(k) = rew.iter().position(|x| !x.is_finite()) {
            return value_err(format!("rew[{k}] is not finite"));
        }
        if terminated.shape() != [rows] {
            return value_err(format!("terminated must have shape ({rows},), got {:?}", terminated.shape()));
        }
        let term: Vec<bool> = terminated.as_array().iter().copied().collect();
        if step >= u32::MAX as u64 {
            return value_err("the learner's step counter is at its limit (2³² − 1)");
        }
        let t = step as u32;
        let n = cfg.batch_size;
        let l = &mut self.l;
        guarded(&mut self.broken, "Learner", || {
            with_l!(l, l => run_step(l, &obs, &act, &rew, &next_obs, &term));
            let d = PyDict::new(py);
            d.set_item("step", step)?;
            let idx: Vec<u32> = (0..n as u32).map(|b| draws::minibatch_index(seed, t, b, rows as u32)).collect();
            d.set_item("indices", PyArray1::from_vec(py, idx))?;
            let noise = |off: usize| -> Vec<f32> {
                (0..n * a).map(|g| draws::normal(seed, streams::UPDATE_NOISE, t, (off + g) as u32)).collect()
            };
            d.set_item("eps", PyArray1::from_vec(py, noise(0)).reshape([n, a])?)?;
            match cfg.variant {
                Variant::V2 => d.set_item("eps2", PyArray1::from_vec(py, noise(n * a)).reshape([n, a])?)?,
                Variant::V1 => d.set_item("eps2", py.None())?,
            }
            Ok(d)
        })
    }

    #[getter]
    fn backend(&self) -> &str {
        &self.backend
    }
    #[getter]
    fn steps(&self) -> u64 {
        with_l!(&self.l, l => l.steps())
    }
    #[getter]
    fn seed(&self) -> u64 {
        with_l!(&self.l, l => l.seed())
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        with_l!(&self.l, l => l.obs_dim())
    }
    #[getter]
    fn act_dim(&self) -> usize {
        with_l!(&self.l, l => l.act_dim())
    }
    /// The config as JSON.
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        let c = with_l!(&self.l, l => l.config().clone());
        serde_json::to_string(&c).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
}

/// `draws::minibatch_index(seed, step, b, bound)` for `b < n` (uint32).
#[pyfunction]
pub fn minibatch_indices<'py>(py: Python<'py>, seed: u64, step: u32, n: usize, bound: u32) -> PyResult<Bound<'py, PyArray1<u32>>> {
    if bound == 0 || n > MAX_ROWS {
        return value_err(format!("need bound ≥ 1 and n ≤ {MAX_ROWS}"));
    }
    let v: Vec<u32> = (0..n as u32).map(|b| draws::minibatch_index(seed, step, b, bound)).collect();
    Ok(PyArray1::from_vec(py, v))
}

/// `draws::normal(seed, UPDATE_NOISE, step, offset + g)` for `g < n` (float32): the update noise
/// of gradient step `step` (slot 0 at offset 0, slot 1 at offset batch × act_dim).
#[pyfunction]
pub fn update_noise<'py>(py: Python<'py>, seed: u64, step: u32, offset: u32, n: usize) -> PyResult<Bound<'py, PyArray1<f32>>> {
    if n > MAX_ROWS || offset as u64 + n as u64 > u32::MAX as u64 {
        return value_err("noise range out of bounds");
    }
    let v: Vec<f32> = (0..n as u32).map(|g| draws::normal(seed, streams::UPDATE_NOISE, step, offset + g)).collect();
    Ok(PyArray1::from_vec(py, v))
}
