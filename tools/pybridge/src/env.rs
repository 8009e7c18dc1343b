//! `_native.Pool`: the native env pool behind `asac_gpu.VectorEnv`.
//!
//! Data path of `step`: NumPy actions `(N, A)` float64 (or float32) → one copy into a Rust
//! vector (so no Python code can change them while the GIL is released) → `EnvPool::step_f64`
//! (or `step`) on the pool's worker threads with the GIL released → one copy of each slab
//! (`obs_f64`, `reward`, `terminated`, `truncated`, `unstable`, and `final_obs_f64` when an env
//! ended) into a fresh NumPy array. The arrays are never views of the slabs: the next step
//! overwrites the slabs in place, and Gymnasium's contract is that returned data is not reused.

use std::path::PathBuf;
use std::sync::Mutex;

use asac_gpu::envs::assets::Assets;
use asac_gpu::envs::pool::{EnvPool, PoolConfig};
use asac_gpu::rng::{Philox, streams};
use numpy::prelude::*;
use numpy::{Element, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyIndexError, PyRuntimeError};
use pyo3::prelude::*;

use crate::{BridgeError, as_value, guarded, value_err};

/// The most envs and worker threads one pool may have (guards against allocation aborts).
const MAX_ENVS: usize = 1 << 20;
const MAX_THREADS: usize = 1024;

struct State {
    pool: EnvPool,
    broken: bool,
}

/// The native env pool (see the module docs). Use `asac_gpu.VectorEnv`, which wraps it.
#[pyclass(module = "asac_gpu._native", name = "Pool")]
pub struct Pool {
    state: Mutex<State>,
    env_id: String,
    num_envs: usize,
    obs_dim: usize,
    act_dim: usize,
    nq: usize,
    nv: usize,
    frame_skip: usize,
    dt: f64,
    timestep: f64,
    threads: usize,
    seed: u64,
    xml_path: PathBuf,
    ctrl_lo: Vec<f64>,
    ctrl_hi: Vec<f64>,
}

/// What one step returns: obs, rewards, terminated, truncated, unstable, final_obs (or None when
/// no env ended).
type StepOut<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Option<Bound<'py, PyArray2<f64>>>,
);

fn arr2<'py>(py: Python<'py>, data: &[f64], rows: usize, cols: usize) -> PyResult<Bound<'py, PyArray2<f64>>> {
    PyArray1::from_slice(py, data).reshape([rows, cols])
}

impl Pool {
    /// Lock the pool for one call. A second thread using the same pool at the same time gets an
    /// error instead of waiting (waiting while holding the GIL could deadlock with a step that
    /// released it).
    fn with<T>(&self, f: impl FnOnce(&mut EnvPool) -> PyResult<T>) -> PyResult<T> {
        let mut g = match self.state.try_lock() {
            Ok(g) => g,
            Err(std::sync::TryLockError::WouldBlock) => {
                return Err(PyRuntimeError::new_err(
                    "this VectorEnv is being used by another thread; a VectorEnv is not thread-safe",
                ));
            }
            Err(std::sync::TryLockError::Poisoned(p)) => p.into_inner(),
        };
        let st = &mut *g;
        let pool = &mut st.pool;
        guarded(&mut st.broken, "VectorEnv", || f(pool))
    }

    fn index(&self, i: i64) -> PyResult<usize> {
        if i < 0 || i as u64 >= self.num_envs as u64 {
            return Err(PyIndexError::new_err(format!(
                "env index {i} is out of range for a VectorEnv of {} envs (valid: 0..={})",
                self.num_envs,
                self.num_envs - 1
            )));
        }
        Ok(i as usize)
    }

    fn step_impl<'py, T: Element + Copy + Send + Sync>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, T>,
        step: fn(&mut EnvPool, &[T]) -> anyhow::Result<()>,
    ) -> PyResult<StepOut<'py>> {
        let shape = actions.shape();
        if shape != [self.num_envs, self.act_dim] {
            return Err(BridgeError::Value(format!(
                "actions must have shape (num_envs, act_dim) = ({}, {}) for {}, got {:?}",
                self.num_envs, self.act_dim, self.env_id, shape
            ))
            .into());
        }
        let acts: Vec<T> = actions.as_array().iter().copied().collect();
        let (n, o) = (self.num_envs, self.obs_dim);
        self.with(|pool| {
            // Step with the GIL released, then copy the slabs out with it held.
            py.detach(|| step(pool, &acts)).map_err(as_value)?;
            let any_done = pool.terminated().iter().zip(pool.truncated()).any(|(a, b)| *a || *b);
            Ok((
                arr2(py, pool.obs_f64(), n, o)?,
                PyArray1::from_slice(py, pool.reward()),
                PyArray1::from_slice(py, pool.terminated()),
                PyArray1::from_slice(py, pool.truncated()),
                PyArray1::from_slice(py, pool.unstable()),
                if any_done { Some(arr2(py, pool.final_obs_f64(), n, o)?) } else { None },
            ))
        })
    }
}

#[pymethods]
impl Pool {
    /// `Pool(env_id, num_envs, seed, threads=None)`: N envs of a Gymnasium-v5 id, env `i`
    /// resetting from RNG stream `(seed, ENV_RESET + i)`; `threads=None` uses every core.
    #[new]
    #[pyo3(signature = (env_id, num_envs, seed, threads=None))]
    fn new(env_id: &str, num_envs: i64, seed: u64, threads: Option<i64>) -> PyResult<Self> {
        crate::guarded_fn("VectorEnv()", || {
            if num_envs < 1 || num_envs as u64 > MAX_ENVS as u64 {
                return value_err(format!("num_envs must be in 1..={MAX_ENVS}, got {num_envs}"));
            }
            if let Some(t) = threads
                && (t < 1 || t as u64 > MAX_THREADS as u64)
            {
                return value_err(format!("threads must be None or in 1..={MAX_THREADS}, got {t}"));
            }
            let task = asac_gpu::envs::task(env_id).map_err(as_value)?;
            let assets = Assets::resolve(None).map_err(as_value)?;
            let cfg = PoolConfig {
                threads: threads.map(|t| t as usize),
                ..PoolConfig::new(env_id, num_envs as usize, seed)
            };
            let pool = EnvPool::new(&cfg, &assets).map_err(as_value)?;
            let spec = task.spec();
            let env = pool.env(0);
            let (lo, hi) = env.ctrl_range();
            let m = pool.model().ffi();
            let xml_path = assets.dir.join(spec.xml);
            Ok(Pool {
                env_id: spec.id.to_string(),
                num_envs: pool.num_envs(),
                obs_dim: pool.obs_dim(),
                act_dim: pool.act_dim(),
                nq: m.nq as usize,
                nv: m.nv as usize,
                frame_skip: spec.frame_skip,
                dt: env.dt(),
                timestep: m.opt.timestep,
                threads: pool.threads(),
                seed,
                xml_path: xml_path.canonicalize().unwrap_or(xml_path),
                ctrl_lo: lo.to_vec(),
                ctrl_hi: hi.to_vec(),
                state: Mutex::new(State { pool, broken: false }),
            })
        })
    }

    /// Reset every env and return the observations `(N, O)` float64. With `seed`, env `i`'s reset
    /// RNG restarts at stream `(seed, ENV_RESET + i)` first; without, each env continues its stream.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (n, o) = (self.num_envs, self.obs_dim);
        let obs = self.with(|pool| {
            if let Some(s) = seed {
                for i in 0..n {
                    pool.env_mut(i).set_rng(Philox::new(s, streams::ENV_RESET + i as u64));
                }
            }
            pool.reset_all();
            Ok(pool.obs_f64().to_vec())
        })?;
        arr2(py, &obs, n, o)
    }

    /// Step with float64 actions `(N, A)` (passed to MuJoCo unrounded). Returns
    /// `(obs, rewards, terminated, truncated, unstable, final_obs or None)`.
    fn step_f64<'py>(&self, py: Python<'py>, actions: PyReadonlyArray2<'py, f64>) -> PyResult<StepOut<'py>> {
        self.step_impl(py, actions, EnvPool::step_f64)
    }

    /// As `step_f64` with float32 actions (widened to float64 exactly, as training does).
    fn step_f32<'py>(&self, py: Python<'py>, actions: PyReadonlyArray2<'py, f32>) -> PyResult<StepOut<'py>> {
        self.step_impl(py, actions, EnvPool::step)
    }

    /// The current observations `(N, O)` float64 (after auto-reset: new episodes' first obs).
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let obs = self.with(|pool| Ok(pool.obs_f64().to_vec()))?;
        arr2(py, &obs, self.num_envs, self.obs_dim)
    }

    /// `(qpos, qvel)` of env `i` (copies).
    fn get_state<'py>(&self, py: Python<'py>, i: i64) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>)> {
        let i = self.index(i)?;
        let (q, v) = self.with(|pool| {
            let d = pool.env(i).data();
            Ok((d.qpos().to_vec(), d.qvel().to_vec()))
        })?;
        Ok((PyArray1::from_vec(py, q), PyArray1::from_vec(py, v)))
    }

    /// Gymnasium's `unwrapped.set_state(qpos, qvel)` on env `i` (then `mj_forward`); starts a new
    /// episode (time-limit counter 0). Returns env `i`'s observation in that state.
    fn set_state<'py>(
        &self,
        py: Python<'py>,
        i: i64,
        qpos: PyReadonlyArray1<'py, f64>,
        qvel: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let i = self.index(i)?;
        let q: Vec<f64> = qpos.as_array().iter().copied().collect();
        let v: Vec<f64> = qvel.as_array().iter().copied().collect();
        if q.len() != self.nq || v.len() != self.nv {
            return Err(BridgeError::Value(format!(
                "{} needs qpos of length nq = {} and qvel of length nv = {}, got {} and {}",
                self.env_id,
                self.nq,
                self.nv,
                q.len(),
                v.len()
            ))
            .into());
        }
        if let Some(k) = q.iter().chain(&v).position(|x| !x.is_finite()) {
            let (which, j) = if k < self.nq { ("qpos", k) } else { ("qvel", k - self.nq) };
            return Err(BridgeError::Value(format!("{which}[{j}] is not finite; states must be finite")).into());
        }
        let mut obs = vec![0.0; self.obs_dim];
        self.with(|pool| {
            pool.env_mut(i).set_state(&q, &v, &mut obs);
            Ok(())
        })?;
        Ok(PyArray1::from_vec(py, obs))
    }

    /// Env `i`'s full integration state (`mj_getState(mjSTATE_INTEGRATION)`), for bitwise
    /// comparisons with another MuJoCo (e.g. the `mujoco` package's `mj_setState`).
    fn get_integration_state<'py>(&self, py: Python<'py>, i: i64) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let i = self.index(i)?;
        let s = self.with(|pool| Ok(pool.env(i).integration_state().to_vec()))?;
        Ok(PyArray1::from_vec(py, s))
    }

    /// Steps env `i` has taken in its current episode.
    fn elapsed(&self, i: i64) -> PyResult<u32> {
        let i = self.index(i)?;
        self.with(|pool| Ok(pool.env(i).elapsed))
    }

    /// Per-env return and length of the running episodes.
    fn episode_stats<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<u32>>)> {
        let (r, l) = self.with(|pool| Ok((pool.episode_return().to_vec(), pool.episode_length().to_vec())))?;
        Ok((PyArray1::from_vec(py, r), PyArray1::from_vec(py, l)))
    }

    /// Env steps that raised a MuJoCo instability warning since the pool was built.
    fn instabilities(&self) -> PyResult<u64> {
        self.with(|pool| Ok(pool.instabilities()))
    }

    #[getter]
    fn env_id(&self) -> &str {
        &self.env_id
    }
    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    #[getter]
    fn act_dim(&self) -> usize {
        self.act_dim
    }
    #[getter]
    fn nq(&self) -> usize {
        self.nq
    }
    #[getter]
    fn nv(&self) -> usize {
        self.nv
    }
    #[getter]
    fn frame_skip(&self) -> usize {
        self.frame_skip
    }
    /// `opt.timestep × frame_skip`.
    #[getter]
    fn dt(&self) -> f64 {
        self.dt
    }
    #[getter]
    fn timestep(&self) -> f64 {
        self.timestep
    }
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }
    /// The MJCF file the envs were loaded from (sha256-verified Gymnasium 1.4.0 asset).
    #[getter]
    fn xml_path(&self) -> String {
        self.xml_path.display().to_string()
    }
    /// The actuators' ctrlrange `(low, high)`, float64.
    #[getter]
    fn ctrl_range<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>) {
        (PyArray1::from_slice(py, &self.ctrl_lo), PyArray1::from_slice(py, &self.ctrl_hi))
    }
}
