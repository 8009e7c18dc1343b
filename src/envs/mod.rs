//! The Gymnasium-v5 MuJoCo tasks, natively: one file per task under `tasks/`, one [`Env`] type
//! that runs any of them, and the batched [`pool::EnvPool`].
//!
//! Data path of one env step: `action (f64) → data.ctrl → mj_step × frame_skip →
//! mj_rnePostConstraint → Task::outcome (reward terms, termination) → Task::observe`.
//! Nothing else touches `mjData` between steps (the stale-kinematics rule of the spec §1.3).
//!
//! Adding a task = one file in `tasks/` implementing [`Task`] plus one line in [`REGISTRY`].

pub mod assets;
pub mod pool;
pub mod tasks;

use std::sync::Arc;

use anyhow::{Result, bail};
use mujoco_rs::prelude::*;

use crate::rng::Philox;

/// Gymnasium's `TimeLimit` for every v5 task.
pub const MAX_EPISODE_STEPS: u32 = 1000;

/// The most reward terms a task reports.
pub const MAX_TERMS: usize = 4;

/// Static facts of a task.
#[derive(Debug, Clone, Copy)]
pub struct TaskSpec {
    /// Gymnasium id, e.g. `"Hopper-v5"`.
    pub id: &'static str,
    /// MJCF file name in the assets directory.
    pub xml: &'static str,
    /// sha256 of that file as shipped by gymnasium 1.4.0.
    pub xml_sha256: &'static str,
    pub frame_skip: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Names of the reported reward terms, in the order of [`Outcome::terms`]
    /// (Gymnasium's info keys, e.g. `reward_forward`).
    pub term_names: &'static [&'static str],
}

/// What a step produced, before the observation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Outcome {
    pub reward: f64,
    pub terminated: bool,
    /// The reward terms, as Gymnasium's info reports them (signed: costs are negative).
    pub terms: [f64; MAX_TERMS],
}

/// The task-specific part of an env. Implementations are stateless (`&self`): all state is in
/// `MjData` plus the `Before` value the env keeps between steps.
pub trait Task: Send + Sync + 'static {
    fn spec(&self) -> &'static TaskSpec;

    /// Draw the reset state into `qpos`/`qvel` (which hold `qpos0` and zeros on entry).
    /// Position draws come first, then velocity draws (Gymnasium's order).
    fn reset_noise(&self, rng: &mut Philox, qpos: &mut [f64], qvel: &mut [f64]);

    /// The reference position read just before stepping (x, y) — e.g. qpos[0], Ant's stale
    /// `xpos[1]`, Humanoid's stale COM. Tasks that need none return zeros.
    fn before(&self, data: &MjData<Arc<MjModel>>) -> [f64; 2];

    /// Reward terms and termination after the step. `action` is the raw action (f64).
    fn outcome(&self, data: &MjData<Arc<MjModel>>, before: [f64; 2], action: &[f64], dt: f64) -> Outcome;

    /// Write the observation (length `spec().obs_dim`).
    fn observe(&self, data: &MjData<Arc<MjModel>>, obs: &mut [f64]);
}

/// The task registry: Gymnasium id → implementation.
pub static REGISTRY: &[&dyn Task] = &[
    &tasks::hopper::Hopper,
    &tasks::walker2d::Walker2d,
    &tasks::half_cheetah::HalfCheetah,
    &tasks::ant::Ant,
    &tasks::humanoid::Humanoid,
    &tasks::inverted_double_pendulum::InvertedDoublePendulum,
    &tasks::inverted_pendulum::InvertedPendulum,
];

/// Look a task up by its Gymnasium id.
pub fn task(id: &str) -> Result<&'static dyn Task> {
    match REGISTRY.iter().find(|t| t.spec().id == id) {
        Some(t) => Ok(*t),
        None => {
            let known: Vec<&str> = REGISTRY.iter().map(|t| t.spec().id).collect();
            bail!("unknown env id '{id}'; known ids: {}", known.join(", "))
        }
    }
}

/// Sum in NumPy's order (spec §1.6): left to right below 8 elements; from 8 to 128, eight lane
/// accumulators combined pairwise, then the tail. (Arrays here never exceed 128 elements.)
pub fn np_sum(xs: impl ExactSizeIterator<Item = f64> + Clone) -> f64 {
    let n = xs.len();
    if n < 8 {
        return xs.fold(0.0, |a, x| a + x);
    }
    debug_assert!(n <= 128, "np_sum models NumPy's pairwise sum only up to 128 elements");
    let v: Vec<f64> = xs.collect();
    let full = n - n % 8;
    let mut l = [0.0f64; 8];
    l.copy_from_slice(&v[..8]);
    for i in (8..full).step_by(8) {
        for j in 0..8 {
            l[j] += v[i + j];
        }
    }
    let mut s = ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]));
    for x in &v[full..] {
        s += x;
    }
    s
}

/// `Σ xᵢ²` in NumPy's order.
pub fn np_sum_sq(xs: &[f64]) -> f64 {
    np_sum(xs.iter().map(|x| x * x))
}

/// Result of one [`Env::step`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepInfo {
    pub outcome: Outcome,
    pub truncated: bool,
    /// MuJoCo raised an instability warning (bad qpos/qvel/qacc) during this step; the env's state
    /// is not trustworthy and the caller must reset it.
    pub unstable: bool,
}

/// MuJoCo warnings that mean the simulation blew up.
const INSTABILITY_WARNINGS: [MjtWarning; 3] =
    [MjtWarning::mjWARN_BADQPOS, MjtWarning::mjWARN_BADQVEL, MjtWarning::mjWARN_BADQACC];

/// One native env: a task, its `MjData`, its reset RNG and its episode bookkeeping.
pub struct Env {
    task: &'static dyn Task,
    data: MjData<Arc<MjModel>>,
    rng: Philox,
    dt: f64,
    ctrl_lo: Vec<f64>,
    ctrl_hi: Vec<f64>,
    /// Steps taken in the current episode.
    pub elapsed: u32,
    warnings_seen: i32,
    /// A restored pre-step reference position, used by the next step instead of reading the
    /// (not restorable) stale kinematics: see [`Env::restore`].
    pending_before: Option<[f64; 2]>,
}

/// Everything needed to continue an env bitwise ([`Env::save`] / [`Env::restore`]): the full
/// integration state, the pre-step reference position (it comes from stale kinematics, which no
/// MuJoCo state holds), the step count and the reset RNG.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvState {
    pub integration: Vec<f64>,
    pub before: [f64; 2],
    pub elapsed: u32,
    pub rng: Philox,
}

impl Env {
    /// A fresh env on a loaded model; call [`Env::reset`] before stepping.
    pub fn new(task: &'static dyn Task, model: Arc<MjModel>, rng: Philox) -> Self {
        let m = model.ffi();
        let dt = m.opt.timestep * task.spec().frame_skip as f64;
        let nu = m.nu as usize;
        let range = unsafe { std::slice::from_raw_parts(m.actuator_ctrlrange as *const f64, 2 * nu) };
        let ctrl_lo = (0..nu).map(|i| range[2 * i]).collect();
        let ctrl_hi = (0..nu).map(|i| range[2 * i + 1]).collect();
        let data = MjData::new(model);
        Self { task, data, rng, dt, ctrl_lo, ctrl_hi, elapsed: 0, warnings_seen: 0, pending_before: None }
    }

    pub fn task(&self) -> &'static dyn Task {
        self.task
    }
    pub fn spec(&self) -> &'static TaskSpec {
        self.task.spec()
    }
    /// `opt.timestep × frame_skip`, the double product as Gymnasium computes it.
    pub fn dt(&self) -> f64 {
        self.dt
    }
    /// The actuators' `ctrlrange` (f64, as in the model).
    pub fn ctrl_range(&self) -> (&[f64], &[f64]) {
        (&self.ctrl_lo, &self.ctrl_hi)
    }
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }
    pub fn rng(&self) -> &Philox {
        &self.rng
    }
    pub fn set_rng(&mut self, rng: Philox) {
        self.rng = rng;
    }

    /// Gymnasium's `reset`: `mj_resetData`, noise (qpos draws, then qvel), `set_state`
    /// (`mj_forward`), then the observation.
    pub fn reset(&mut self, obs: &mut [f64]) {
        self.data.reset();
        let (nq, nv) = (self.data.qpos().len(), self.data.qvel().len());
        let mut qpos = self.data.qpos().to_vec();
        let mut qvel = vec![0.0; nv];
        debug_assert_eq!(qpos.len(), nq);
        self.task.reset_noise(&mut self.rng, &mut qpos, &mut qvel);
        self.set_state(&qpos, &qvel, obs);
    }

    /// Gymnasium's `set_state(qpos, qvel)` (+ `mj_forward`) and the observation; starts a new
    /// episode. Lengths must be nq and nv. Like Gymnasium's it does not clear the rest of
    /// `mjData` (time, ctrl, `qacc_warmstart`): call [`Env::reset`] first to reproduce
    /// Gymnasium's `reset()` followed by `unwrapped.set_state(...)` bit for bit.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64], obs: &mut [f64]) {
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.elapsed = 0;
        self.pending_before = None;
        self.warnings_seen = self.warning_count();
        self.task.observe(&self.data, obs);
    }

    /// Restore the full integration state (`mj_setState`, `mjSTATE_INTEGRATION`): with
    /// [`Env::step_from`], the re-synced parity mode of the spec §8.
    pub fn set_integration_state(&mut self, state: &[f64]) -> Result<()> {
        self.data.set_state(state, MjtState::mjSTATE_INTEGRATION as u32).map_err(|e| anyhow::anyhow!("set_state: {e}"))
    }

    /// The full integration state (`mj_getState`, `mjSTATE_INTEGRATION`).
    pub fn integration_state(&self) -> Box<[f64]> {
        self.data.state(MjtState::mjSTATE_INTEGRATION as u32)
    }

    fn warning_count(&self) -> i32 {
        let w = &self.data.ffi().warning;
        INSTABILITY_WARNINGS.iter().map(|k| w[*k as usize].number).sum()
    }

    /// One Gymnasium step with the raw action (never clipped: MuJoCo clamps inside the actuator).
    /// Writes the observation; the caller handles auto-reset.
    pub fn step(&mut self, action: &[f64], obs: &mut [f64]) -> StepInfo {
        let before = self.pending_before.take().unwrap_or_else(|| self.task.before(&self.data));
        self.step_from(before, action, obs)
    }

    /// The env's resumable state.
    pub fn save(&self) -> EnvState {
        EnvState {
            integration: self.integration_state().to_vec(),
            before: self.pending_before.unwrap_or_else(|| self.task.before(&self.data)),
            elapsed: self.elapsed,
            rng: self.rng.clone(),
        }
    }

    /// Continue from a saved state: the next [`Env::step`] does exactly what the saved env's
    /// next step would have done. (Derived `mjData` fields are not restored; observations must
    /// be kept by the caller, as the pool does.)
    pub fn restore(&mut self, st: &EnvState) -> Result<()> {
        self.set_integration_state(&st.integration)?;
        self.pending_before = Some(st.before);
        self.elapsed = st.elapsed;
        self.rng = st.rng.clone();
        self.warnings_seen = self.warning_count();
        Ok(())
    }

    /// As [`Env::step`] but with the pre-step reference position given instead of read from
    /// `mjData` (re-synced parity mode: `xpos`/`xipos` are not part of the integration state).
    pub fn step_from(&mut self, before: [f64; 2], action: &[f64], obs: &mut [f64]) -> StepInfo {
        debug_assert_eq!(action.len(), self.ctrl_lo.len());
        self.data.ctrl_mut().copy_from_slice(action);
        for _ in 0..self.task.spec().frame_skip {
            self.data.step();
        }
        self.data.rne_post_constraint();
        self.elapsed += 1;
        let outcome = self.task.outcome(&self.data, before, action, self.dt);
        self.task.observe(&self.data, obs);
        let w = self.warning_count();
        let unstable = w != self.warnings_seen;
        self.warnings_seen = w;
        StepInfo { outcome, truncated: self.elapsed >= MAX_EPISODE_STEPS, unstable }
    }

    /// Mutable access for tests that force a state (e.g. a forced instability).
    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }
}

/// Load a task's model from the assets dir (sha256-checked).
pub fn load_model(task: &dyn Task, assets: &assets::Assets) -> Result<Arc<MjModel>> {
    let path = assets.verified(task.spec().xml, task.spec().xml_sha256)?;
    let model =
        MjModel::from_xml(&path).map_err(|e| anyhow::anyhow!("MuJoCo could not load {}: {e}", path.display()))?;
    Ok(Arc::new(model))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn np_sum_matches_numpy_order() {
        // 17 elements: lanes over 2 full blocks, then one tail element.
        let v: Vec<f64> = (0..17).map(|i| 0.1 * i as f64 + 1e-17 * (i * i) as f64).collect();
        let full = 16;
        let mut l = [0.0; 8];
        for j in 0..8 {
            l[j] = v[j] + v[j + 8];
        }
        let mut want = ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]));
        want += v[full];
        assert_eq!(np_sum(v.iter().copied()), want);
        assert_eq!(np_sum([1.0, 2.0, 3.0].into_iter()), 6.0);
    }

    #[test]
    fn unknown_id_lists_known_ones() {
        let e = task("Hopper-v4").err().unwrap().to_string();
        assert!(e.contains("unknown env id 'Hopper-v4'"), "{e}");
        for t in REGISTRY {
            assert!(e.contains(t.spec().id));
        }
    }
}
