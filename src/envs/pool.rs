//! The batched env pool: N native MuJoCo envs on a persistent pool of T worker threads, stepping
//! in lockstep (the MJX-style batched interface, fed by native MuJoCo).
//!
//! Data path: `actions[N×A] f32 → (T threads, contiguous env ranges) Env::step → slabs
//! obs[N×O] f32/f64, reward[N], terminated[N], truncated[N], final_obs[N×O] → auto-reset`.
//!
//! Every slab is allocated once in [`EnvPool::new`] and overwritten in place by each step.
//! Env `i` owns its reset RNG, seeded from `(seed, stream_base + i)`, and nothing in a step
//! depends on which thread ran it, so results are bitwise identical for any thread count.
//!
//! ## Auto-reset contract (same-step reset)
//!
//! After `step(actions)`, for each env `i`:
//!
//! | what happened in step t          | `terminated[i]` | `truncated[i]` | `unstable[i]` | `final_obs[i]`        | `obs[i]`                 | `reward[i]`        |
//! |----------------------------------|-----------------|----------------|---------------|-----------------------|--------------------------|--------------------|
//! | episode goes on                  | false           | false          | false         | stale (do not read)   | obs after step t         | reward of step t   |
//! | task terminated (unhealthy)      | true            | false          | false         | obs after step t      | first obs of new episode | reward of step t   |
//! | 1000th step (time limit)         | false           | true           | false         | obs after step t      | first obs of new episode | reward of step t   |
//! | both on the 1000th step          | true            | true           | false         | obs after step t      | first obs of new episode | reward of step t   |
//! | MuJoCo instability warning       | false           | true           | true          | obs after step t (unreliable) | first obs of new episode | reward of step t (unreliable) |
//!
//! `done(i) = terminated[i] || truncated[i]` says `final_obs[i]` is valid. Bootstrap targets use
//! `1 − terminated` (never `truncated`). Transitions with `unstable[i]` should be dropped; they
//! are counted in [`EnvPool::instabilities`] and never abort the run. Episode statistics of
//! episodes that ended in step t are in [`EnvPool::finished`] (return, length) until the next
//! step; running per-env return/length are [`EnvPool::episode_return`] / [`EnvPool::episode_length`].
//! The reset uses the env's own RNG stream, continuing it (episode k of env i draws the k-th
//! reset from stream `stream_base + i`).

use std::sync::Arc;

use anyhow::{Result, bail};
use mujoco_rs::prelude::MjModel;

use crate::envs::{Env, EnvState, Task, assets::Assets, load_model};
use crate::rng::{Philox, streams};

/// How to build a pool.
#[derive(Debug, Clone)]
pub struct PoolConfig {
    pub env_id: String,
    pub num_envs: usize,
    pub seed: u64,
    /// Worker threads; `None` = the machine's cores.
    pub threads: Option<usize>,
    /// Env `i` resets from RNG stream `stream_base + i` (training and evaluation pools differ).
    pub stream_base: u64,
}

impl PoolConfig {
    pub fn new(env_id: &str, num_envs: usize, seed: u64) -> Self {
        Self { env_id: env_id.to_string(), num_envs, seed, threads: None, stream_base: streams::ENV_RESET }
    }
}

/// The resumable state of a pool ([`EnvPool::save`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoolState {
    pub env_id: String,
    pub envs: Vec<EnvState>,
    /// The current observations (f64), which cannot be recomputed from the integration state.
    pub obs: Vec<f64>,
    pub episode_return: Vec<f64>,
    pub episode_length: Vec<u32>,
    pub instabilities: u64,
}

/// An episode that ended in the last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Finished {
    pub env: usize,
    pub ret: f64,
    pub len: u32,
    pub terminated: bool,
}

/// Per-env outputs of one step, owned by the worker that runs the env (disjoint slices).
/// `T` is the action element type (`f32` for [`EnvPool::step`], `f64` for [`EnvPool::step_f64`]).
struct Lane<'a, T> {
    index: usize,
    env: &'a mut Env,
    act: &'a [T],
    obs: &'a mut [f32],
    obs64: &'a mut [f64],
    final_obs: &'a mut [f32],
    final_obs64: &'a mut [f64],
    reward: &'a mut f64,
    terminated: &'a mut bool,
    truncated: &'a mut bool,
    unstable: &'a mut bool,
    ep_ret: &'a mut f64,
    ep_len: &'a mut u32,
    finished: &'a mut Option<Finished>,
}

pub struct EnvPool {
    task: &'static dyn Task,
    model: Arc<MjModel>,
    envs: Vec<Env>,
    workers: rayon::ThreadPool,
    threads: usize,
    obs_dim: usize,
    act_dim: usize,
    action64: Vec<f64>,
    obs: Vec<f32>,
    obs64: Vec<f64>,
    final_obs: Vec<f32>,
    final_obs64: Vec<f64>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    unstable: Vec<bool>,
    ep_ret: Vec<f64>,
    ep_len: Vec<u32>,
    finished_slot: Vec<Option<Finished>>,
    finished: Vec<Finished>,
    instabilities: u64,
}

/// The machine's cores.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

impl EnvPool {
    /// Load the task, build N envs, reset them all.
    pub fn new(cfg: &PoolConfig, assets: &Assets) -> Result<Self> {
        let task = crate::envs::task(&cfg.env_id)?;
        if cfg.num_envs == 0 {
            bail!("--num-envs must be at least 1");
        }
        let threads = cfg.threads.unwrap_or_else(default_threads);
        if threads == 0 {
            bail!("--threads must be at least 1");
        }
        let model = load_model(task, assets)?;
        let workers =
            rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(|i| format!("asac-env-{i}")).build()?;
        let n = cfg.num_envs;
        let (o, a) = (task.spec().obs_dim, task.spec().act_dim);
        let envs =
            (0..n).map(|i| Env::new(task, model.clone(), Philox::new(cfg.seed, cfg.stream_base + i as u64))).collect();
        let mut pool = Self {
            task,
            model,
            envs,
            workers,
            threads,
            obs_dim: o,
            act_dim: a,
            action64: vec![0.0; n * a],
            obs: vec![0.0; n * o],
            obs64: vec![0.0; n * o],
            final_obs: vec![0.0; n * o],
            final_obs64: vec![0.0; n * o],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            unstable: vec![false; n],
            ep_ret: vec![0.0; n],
            ep_len: vec![0; n],
            finished_slot: vec![None; n],
            finished: Vec::with_capacity(n),
            instabilities: 0,
        };
        pool.reset_all();
        Ok(pool)
    }

    /// Reset every env (continuing each env's RNG stream) and clear the episode counters.
    pub fn reset_all(&mut self) {
        let o = self.obs_dim;
        for (i, env) in self.envs.iter_mut().enumerate() {
            let obs64 = &mut self.obs64[i * o..(i + 1) * o];
            env.reset(obs64);
            for (d, s) in self.obs[i * o..(i + 1) * o].iter_mut().zip(obs64.iter()) {
                *d = *s as f32;
            }
        }
        self.ep_ret.fill(0.0);
        self.ep_len.fill(0);
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.unstable.fill(false);
        self.finished.clear();
    }

    /// Step every env once with `actions` (N×A, row-major, f32) and auto-reset the ended ones
    /// (see the module's contract table). Bad input is an error and changes nothing.
    pub fn step(&mut self, actions: &[f32]) -> Result<()> {
        self.step_with(actions)
    }

    /// [`EnvPool::step`] with f64 actions, passed to MuJoCo unrounded (float64 parity with
    /// Gymnasium for float64 actions; used by the Python bridge). Same contract and errors.
    pub fn step_f64(&mut self, actions: &[f64]) -> Result<()> {
        self.step_with(actions)
    }

    fn step_with<T>(&mut self, actions: &[T]) -> Result<()>
    where
        T: Copy + Into<f64> + Sync + std::fmt::Display,
    {
        let (n, a, o) = (self.envs.len(), self.act_dim, self.obs_dim);
        if actions.len() != n * a {
            bail!(
                "actions has {} values, expected num_envs × act_dim = {n} × {a} = {} for {}",
                actions.len(),
                n * a,
                self.task.spec().id
            );
        }
        if let Some(k) = actions.iter().position(|x| !Into::<f64>::into(*x).is_finite()) {
            bail!("action of env {} (dim {}) is not finite ({}); actions must be finite", k / a, k % a, actions[k]);
        }
        // Split every slab into per-env lanes, then the lanes into T contiguous ranges.
        let mut lanes: Vec<Lane<T>> = Vec::with_capacity(n);
        {
            let mut envs = self.envs.iter_mut();
            let mut act = actions.chunks(a);
            let mut obs = self.obs.chunks_mut(o);
            let mut obs64 = self.obs64.chunks_mut(o);
            let mut fobs = self.final_obs.chunks_mut(o);
            let mut fobs64 = self.final_obs64.chunks_mut(o);
            let mut rew = self.reward.iter_mut();
            let mut term = self.terminated.iter_mut();
            let mut trunc = self.truncated.iter_mut();
            let mut unst = self.unstable.iter_mut();
            let mut eret = self.ep_ret.iter_mut();
            let mut elen = self.ep_len.iter_mut();
            let mut fin = self.finished_slot.iter_mut();
            for index in 0..n {
                lanes.push(Lane {
                    index,
                    env: envs.next().unwrap(),
                    act: act.next().unwrap(),
                    obs: obs.next().unwrap(),
                    obs64: obs64.next().unwrap(),
                    final_obs: fobs.next().unwrap(),
                    final_obs64: fobs64.next().unwrap(),
                    reward: rew.next().unwrap(),
                    terminated: term.next().unwrap(),
                    truncated: trunc.next().unwrap(),
                    unstable: unst.next().unwrap(),
                    ep_ret: eret.next().unwrap(),
                    ep_len: elen.next().unwrap(),
                    finished: fin.next().unwrap(),
                });
            }
        }
        let chunk = n.div_ceil(self.threads);
        let action64 = &mut self.action64;
        self.workers.scope(|s| {
            for (lanes, act64) in lanes.chunks_mut(chunk).zip(action64.chunks_mut(chunk * a)) {
                s.spawn(move |_| {
                    for (j, lane) in lanes.iter_mut().enumerate() {
                        step_lane(lane, &mut act64[j * a..(j + 1) * a]);
                    }
                });
            }
        });
        self.finished.clear();
        for (slot, unstable) in self.finished_slot.iter_mut().zip(&self.unstable) {
            if let Some(f) = slot.take() {
                self.finished.push(f);
            }
            if *unstable {
                self.instabilities += 1;
            }
        }
        Ok(())
    }

    pub fn task(&self) -> &'static dyn Task {
        self.task
    }
    pub fn model(&self) -> &Arc<MjModel> {
        &self.model
    }
    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }
    pub fn threads(&self) -> usize {
        self.threads
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Current observations, N×O f32 (after auto-reset: the new episode's first obs).
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }
    /// The same in f64, exactly as the task computed them.
    pub fn obs_f64(&self) -> &[f64] {
        &self.obs64
    }
    /// Final observations of the envs that ended this step (valid where `done(i)`).
    pub fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }
    pub fn final_obs_f64(&self) -> &[f64] {
        &self.final_obs64
    }
    pub fn reward(&self) -> &[f64] {
        &self.reward
    }
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }
    pub fn unstable(&self) -> &[bool] {
        &self.unstable
    }
    pub fn done(&self, i: usize) -> bool {
        self.terminated[i] || self.truncated[i]
    }
    /// Return of the running episode of each env.
    pub fn episode_return(&self) -> &[f64] {
        &self.ep_ret
    }
    /// Length of the running episode of each env.
    pub fn episode_length(&self) -> &[u32] {
        &self.ep_len
    }
    /// Episodes that ended in the last step, in env order.
    pub fn finished(&self) -> &[Finished] {
        &self.finished
    }
    /// Env steps that raised a MuJoCo instability warning since the pool was built.
    pub fn instabilities(&self) -> u64 {
        self.instabilities
    }
    /// Direct access to one env (tests, state copies, the Python bridge).
    pub fn env_mut(&mut self, i: usize) -> &mut Env {
        &mut self.envs[i]
    }
    pub fn env(&self, i: usize) -> &Env {
        &self.envs[i]
    }
    /// The reset RNG of every env.
    pub fn rngs(&self) -> Vec<Philox> {
        self.envs.iter().map(|e| e.rng().clone()).collect()
    }

    /// Everything needed to continue the pool bitwise (checkpoints).
    pub fn save(&self) -> PoolState {
        PoolState {
            env_id: self.task.spec().id.to_string(),
            envs: self.envs.iter().map(Env::save).collect(),
            obs: self.obs64.clone(),
            episode_return: self.ep_ret.clone(),
            episode_length: self.ep_len.clone(),
            instabilities: self.instabilities,
        }
    }

    /// Continue from [`EnvPool::save`]'s state (same task and number of envs).
    pub fn restore(&mut self, st: &PoolState) -> Result<()> {
        let (n, o) = (self.envs.len(), self.obs_dim);
        if st.env_id != self.task.spec().id || st.envs.len() != n || st.obs.len() != n * o {
            bail!(
                "saved env pool ({}, {} envs) does not match this one ({}, {n} envs)",
                st.env_id,
                st.envs.len(),
                self.task.spec().id
            );
        }
        for (e, s) in self.envs.iter_mut().zip(&st.envs) {
            e.restore(s)?;
        }
        self.obs64.copy_from_slice(&st.obs);
        for (d, s) in self.obs.iter_mut().zip(&st.obs) {
            *d = *s as f32;
        }
        self.ep_ret.copy_from_slice(&st.episode_return);
        self.ep_len.copy_from_slice(&st.episode_length);
        self.instabilities = st.instabilities;
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.unstable.fill(false);
        self.finished.clear();
        Ok(())
    }

    /// The raw physics bound for benchmarks: `steps` lockstep steps of plain `mj_step × frame_skip`
    /// on the same threads and env partition, with no observation, reward or reset logic (see
    /// [`RawPhysics`]). `action_sets` are cycled, one per step. Returns the env-steps done.
    pub fn raw_bound(&self, action_sets: &[Vec<f32>], steps: usize, restore_every: Option<usize>) -> Result<u64> {
        let mut raw = RawPhysics::new(self, restore_every);
        for t in 0..steps {
            raw.step(self, &action_sets[t % action_sets.len()])?;
        }
        Ok((self.envs.len() * steps) as u64)
    }
}

/// Plain `mj_step × frame_skip` on copies of a pool's envs (their current states), partitioned
/// over the pool's threads exactly as [`EnvPool::step`] partitions them. Every `restore_every`
/// steps the copies go back to their start states (`mj_setState`, no `mj_forward`), so that the
/// physics stays in the regime of the pool's episodes (a fallen Hopper lying in contact steps
/// slower than a standing one); `None` never restores.
pub struct RawPhysics {
    datas: Vec<mujoco_rs::prelude::MjData<Arc<MjModel>>>,
    starts: Vec<Box<[f64]>>,
    every: usize,
    t: usize,
}

impl RawPhysics {
    pub fn new(pool: &EnvPool, restore_every: Option<usize>) -> Self {
        let spec = mujoco_rs::prelude::MjtState::mjSTATE_INTEGRATION as u32;
        let starts: Vec<Box<[f64]>> = pool.envs.iter().map(|e| e.integration_state()).collect();
        let datas = starts
            .iter()
            .map(|st| {
                let mut d = mujoco_rs::prelude::MjData::new(pool.model.clone());
                d.set_state(st, spec).expect("state of the same model");
                d.forward();
                d
            })
            .collect();
        Self { datas, starts, every: restore_every.unwrap_or(usize::MAX).max(1), t: 0 }
    }

    /// One lockstep step on `pool`'s threads.
    pub fn step(&mut self, pool: &EnvPool, actions: &[f32]) -> Result<()> {
        let (n, a) = (self.datas.len(), pool.act_dim);
        if actions.len() != n * a {
            bail!("raw physics needs {} action values, got {}", n * a, actions.len());
        }
        let frame_skip = pool.task.spec().frame_skip;
        let spec = mujoco_rs::prelude::MjtState::mjSTATE_INTEGRATION as u32;
        let restore = self.t > 0 && self.t.is_multiple_of(self.every);
        self.t += 1;
        let chunk = n.div_ceil(pool.threads);
        let starts = &self.starts;
        let datas = &mut self.datas;
        pool.workers.scope(|s| {
            for ((ds, acts), st) in datas.chunks_mut(chunk).zip(actions.chunks(chunk * a)).zip(starts.chunks(chunk)) {
                s.spawn(move |_| {
                    for ((d, act), st) in ds.iter_mut().zip(acts.chunks(a)).zip(st) {
                        if restore {
                            d.set_state(st, spec).expect("state of the same model");
                        }
                        for (c, x) in d.ctrl_mut().iter_mut().zip(act) {
                            *c = *x as f64;
                        }
                        for _ in 0..frame_skip {
                            d.step();
                        }
                    }
                });
            }
        });
        Ok(())
    }
}

fn step_lane<T: Copy + Into<f64>>(l: &mut Lane<T>, act64: &mut [f64]) {
    for (d, s) in act64.iter_mut().zip(l.act) {
        *d = Into::<f64>::into(*s);
    }
    let info = l.env.step(act64, l.obs64);
    let out = info.outcome;
    *l.reward = out.reward;
    *l.terminated = out.terminated && !info.unstable;
    *l.truncated = info.truncated || info.unstable;
    *l.unstable = info.unstable;
    *l.ep_ret += out.reward;
    *l.ep_len += 1;
    if *l.terminated || *l.truncated {
        l.final_obs64.copy_from_slice(l.obs64);
        for (d, s) in l.final_obs.iter_mut().zip(l.obs64.iter()) {
            *d = *s as f32;
        }
        *l.finished = Some(Finished { env: l.index, ret: *l.ep_ret, len: *l.ep_len, terminated: *l.terminated });
        *l.ep_ret = 0.0;
        *l.ep_len = 0;
        l.env.reset(l.obs64);
    }
    for (d, s) in l.obs.iter_mut().zip(l.obs64.iter()) {
        *d = *s as f32;
    }
}
