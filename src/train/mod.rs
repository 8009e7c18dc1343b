//! The training loop: env pool → learner → logs and checkpoints, written once for any backend.
//!
//! One iteration (a "vector step"): act (uniform random during warm-up, else the stochastic
//! policy on the backend: one upload of obs, one download of actions) → `EnvPool::step` →
//! append the N transitions to the backend's replay ring (`next_obs` = the final observation
//! where an episode ended; `terminated` never set by truncation; unstable steps dropped) →
//! gradient steps per the schedule (`Learner::update`, no host reads inside) → every
//! `log_every` env steps read the learner's metrics back once → evaluation / checkpoint at their
//! intervals.
//!
//! Checkpoints (`<out>/checkpoint.safetensors` + `<out>/replay-<step>.bin`) hold the whole
//! state: learner tensors and counters, replay, the env pool's MuJoCo states and RNGs, the
//! warm-up RNG and the loop's counters, so `--resume` continues bitwise (same `scalars.csv`).
//! A checkpoint also records how many lines each log file had when it was written (`meta.logs`);
//! `--resume` cuts the logs back to that, so they hold exactly what the checkpoint covers.
//!
//! The end of a run (see [`Trainer::run`]) checkpoints first and only then logs the final losses
//! and evaluation (where the intervals did not just do so): those lines are not covered by the
//! checkpoint, so extending a finished run with `--resume --total-steps` drops them and writes
//! the same logs and checkpoint as one uninterrupted run to the larger total.

pub mod config;
pub mod eval;

use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::backend::Backend;
use crate::checkpoint::{self, ReplayRef};
use crate::envs::assets::Assets;
use crate::envs::pool::{EnvPool, PoolConfig, PoolState};
use crate::learner::{Learner, LearnerScalars, Replay, Tensor};
use crate::metrics::{self, Logger};
use crate::rng::{Philox, streams};
use crate::rundir::{RunDir, versions};
pub use config::{BackendChoice, Schedule, TrainConfig};

/// What `config.json` of a run holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunFile {
    pub config: TrainConfig,
    pub versions: Value,
}

/// The loop's own counters (the rest of the state lives in the learner, pool and replay).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct LoopState {
    env_steps: u64,
    /// Paper schedule: episodes ended and transitions collected since the last update round.
    round_episodes: u64,
    round_transitions: u64,
    /// Transitions dropped because MuJoCo flagged the step unstable.
    dropped_unstable: u64,
}

/// Map policy actions in [−1, 1] to the actuators' ctrlrange: `c + h·a` (identity for [−1, 1]).
pub struct ActionScale {
    center: Vec<f32>,
    half: Vec<f32>,
}

impl ActionScale {
    pub fn of(pool: &EnvPool) -> Self {
        let (lo, hi) = pool.env(0).ctrl_range();
        Self {
            center: lo.iter().zip(hi).map(|(l, h)| ((h + l) / 2.0) as f32).collect(),
            half: lo.iter().zip(hi).map(|(l, h)| ((h - l) / 2.0) as f32).collect(),
        }
    }
    pub fn apply(&self, a: &[f32], out: &mut [f32]) {
        let d = self.center.len();
        for (k, (o, x)) in out.iter_mut().zip(a).enumerate() {
            *o = self.center[k % d] + self.half[k % d] * x;
        }
    }
}

/// A training run in progress.
pub struct Trainer<B: Backend> {
    pub cfg: TrainConfig,
    pub learner: Learner<B>,
    replay: Replay<B>,
    pool: EnvPool,
    eval_pool: EnvPool,
    scale: ActionScale,
    warmup_rng: Philox,
    st: LoopState,
    logger: Logger,
    run: RunDir,
    // Preallocated per-vector-step work.
    act: Vec<f32>,
    env_act: Vec<f32>,
    prev_obs: Vec<f32>,
    next_obs: Vec<f32>,
    rew: Vec<f32>,
    // Progress reporting (not part of the state).
    recent_returns: VecDeque<f64>,
    last_eval: Option<(f64, f64)>,
    started: Instant,
    /// Wall-clock seconds spent acting (obs upload, policy, action download — on an asynchronous
    /// backend this includes waiting for queued gradient steps), stepping envs, storing
    /// transitions (replay upload) and recording gradient steps, since this process started.
    phase_s: [f64; 4],
    steps_at_start: (u64, u64),
    /// Env step of the checkpoint on disk, when this trainer wrote it or resumed from it.
    checkpointed_at: Option<u64>,
}

impl<B: Backend> Trainer<B> {
    /// A new run in `cfg.out` (refused if that directory already holds a run).
    pub fn create(backend: B, cfg: TrainConfig, assets: &Assets) -> Result<Self> {
        cfg.validate()?;
        let adapter = backend.name();
        let file = RunFile { config: cfg.clone(), versions: versions(&adapter).to_json() };
        // Build everything that can fail before the run directory is created.
        let parts = Parts::build(backend, &cfg, assets)?;
        let run = RunDir::create(&cfg.out, &serde_json::to_value(&file)?)?;
        let logger = Logger::create(run.path())?;
        Ok(parts.into_trainer(cfg, run, logger))
    }

    /// Continue the run in `dir` from its checkpoint; `total_steps` may extend it (default: the
    /// checkpoint's, i.e. the last total asked for). Everything is checked before any file of
    /// `dir` is touched; then the logs are cut back to what the checkpoint covers.
    pub fn resume(backend: B, dir: &Path, total_steps: Option<u64>, assets: &Assets) -> Result<Self> {
        let run = RunDir::resume(dir)?;
        let file: RunFile = serde_json::from_value(run.config().clone())
            .with_context(|| format!("{}: config.json is not an asac-gpu run config", dir.display()))?;
        let mut cfg = file.config;
        cfg.out = dir.to_path_buf();
        if !checkpoint::exists(dir) {
            bail!("{} has no checkpoint.safetensors to resume from", dir.display());
        }
        let ck = checkpoint::load(dir)?;
        match total_steps {
            Some(t) => cfg.total_steps = t,
            None => {
                if let Some(t) = ck.meta.pointer("/config/total_steps").and_then(Value::as_u64) {
                    cfg.total_steps = t;
                }
            }
        }
        cfg.validate()?;
        let mut parts = Parts::build(backend, &cfg, assets)?;
        let (st, warmup_rng) = parts.load(&cfg, dir, &ck)?;
        truncate_logs(dir, &ck.meta)?;
        // Logs after the checkpoint's step are dropped: the resumed run rewrites them.
        let logger = Logger::resume_at(dir, st.env_steps)?;
        let mut t = parts.into_trainer(cfg, run, logger);
        t.st = st;
        t.warmup_rng = warmup_rng;
        t.checkpointed_at = Some(t.st.env_steps);
        t.steps_at_start = (t.st.env_steps, t.learner.steps());
        Ok(t)
    }

    pub fn env_steps(&self) -> u64 {
        self.st.env_steps
    }
    pub fn run_dir(&self) -> &Path {
        self.run.path()
    }

    /// Run until `total_steps` (or `stop_at_return`), then checkpoint, log and evaluate.
    ///
    /// The log, eval and checkpoint intervals act at every step they cross, the last included.
    /// At the end the state is checkpointed (unless the interval just did), and only then are
    /// the losses and an evaluation logged at the last step, unless the intervals just did:
    /// the checkpoint does not cover these final lines (nor the eval RNGs they advance), so a
    /// `--resume --total-steps` extension drops them and matches an uninterrupted run, and
    /// resuming a finished run merely redoes them.
    pub fn run(&mut self, mut progress: impl FnMut(&Self)) -> Result<()> {
        let c = self.cfg.clone();
        while self.st.env_steps < c.total_steps {
            let before = self.st.env_steps;
            self.vector_step()?;
            self.gradient_steps()?;
            let now = self.st.env_steps;
            let crossed = |every: u64| every > 0 && now / every > before / every;
            if crossed(c.log_every) {
                self.log_learner()?;
                progress(self);
            }
            if crossed(c.eval_every) {
                let (mean, _) = self.evaluate()?;
                if c.stop_at_return.is_some_and(|r| mean >= r) {
                    break;
                }
            }
            if crossed(c.checkpoint_every) {
                self.checkpoint()?;
            }
        }
        // Whether an interval acted at the last step (the last vector step added num_envs; when
        // a finished run is resumed, that step ran before the checkpoint).
        let now = self.st.env_steps;
        let before = now.saturating_sub(self.pool.num_envs() as u64);
        let crossed = |every: u64| every > 0 && now / every > before / every;
        if self.checkpointed_at != Some(now) {
            self.checkpoint()?;
        }
        if !crossed(c.log_every) {
            self.log_learner()?;
        }
        if !crossed(c.eval_every) {
            self.evaluate()?;
        }
        progress(self);
        Ok(())
    }

    /// One vector step: act, step the pool, store the transitions.
    fn vector_step(&mut self) -> Result<()> {
        let (n, a, o) = (self.pool.num_envs(), self.pool.act_dim(), self.pool.obs_dim());
        if self.st.env_steps < self.cfg.warmup_steps {
            for x in self.act.iter_mut() {
                *x = self.warmup_rng.uniform_f32() * 2.0 - 1.0;
            }
        } else {
            let t0 = Instant::now();
            let act = self.learner.act(self.pool.obs(), false);
            self.phase_s[0] += t0.elapsed().as_secs_f64();
            if let Some(i) = act.iter().position(|x| !x.is_finite()) {
                bail!(
                    "policy action became non-finite ({}) at env step {} (env {}, gradient step {}); \
                     stopping. The last good checkpoint in {} is untouched",
                    act[i],
                    self.st.env_steps,
                    i / a,
                    self.learner.steps(),
                    self.run.path().display()
                );
            }
            self.act.copy_from_slice(&act);
        }
        self.scale.apply(&self.act, &mut self.env_act);
        self.prev_obs.copy_from_slice(self.pool.obs());
        let t0 = Instant::now();
        self.pool.step(&self.env_act)?;
        self.phase_s[1] += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        self.next_obs.copy_from_slice(self.pool.obs());
        for i in 0..n {
            if self.pool.done(i) {
                self.next_obs[i * o..(i + 1) * o].copy_from_slice(&self.pool.final_obs()[i * o..(i + 1) * o]);
            }
            self.rew[i] = self.pool.reward()[i] as f32;
        }
        let unstable = self.pool.unstable();
        if unstable.iter().any(|&u| u) {
            // Drop the unreliable transitions; keep the rest in env order.
            let keep: Vec<usize> = (0..n).filter(|&i| !unstable[i]).collect();
            self.st.dropped_unstable += (n - keep.len()) as u64;
            let rows = |v: &[f32], w: usize| -> Vec<f32> {
                keep.iter().flat_map(|&i| v[i * w..(i + 1) * w].to_vec()).collect()
            };
            let term: Vec<bool> = keep.iter().map(|&i| self.pool.terminated()[i]).collect();
            let (po, pa, pr, pn) =
                (rows(&self.prev_obs, o), rows(&self.act, a), rows(&self.rew, 1), rows(&self.next_obs, o));
            self.replay.push(self.learner.backend(), &po, &pa, &pr, &pn, &term);
        } else {
            let term = self.pool.terminated();
            self.replay.push(self.learner.backend(), &self.prev_obs, &self.act, &self.rew, &self.next_obs, term);
        }
        self.phase_s[2] += t0.elapsed().as_secs_f64();
        self.st.env_steps += n as u64;
        self.st.round_transitions += n as u64;
        let step = self.st.env_steps;
        for f in self.pool.finished().to_vec() {
            self.st.round_episodes += 1;
            self.logger.log(step, metrics::EPISODIC_RETURN, f.ret)?;
            self.logger.log(step, metrics::EPISODIC_LENGTH, f.len as f64)?;
            self.recent_returns.push_back(f.ret);
            if self.recent_returns.len() > 20 {
                self.recent_returns.pop_front();
            }
        }
        Ok(())
    }

    /// The schedule: how many gradient steps after this vector step.
    fn gradient_steps(&mut self) -> Result<()> {
        let n = self.pool.num_envs() as u64;
        let learning = self.st.env_steps >= self.cfg.warmup_steps && !self.replay.is_empty();
        let steps = match self.cfg.schedule {
            Schedule::Step => {
                if learning {
                    n * self.cfg.updates_per_step as u64
                } else {
                    0
                }
            }
            Schedule::Paper => {
                if self.st.round_episodes >= n {
                    let t = if learning { self.st.round_transitions } else { 0 };
                    self.st.round_episodes = 0;
                    self.st.round_transitions = 0;
                    t
                } else {
                    0
                }
            }
        };
        if steps > 0 {
            let t0 = Instant::now();
            self.learner.update(&self.replay, steps as usize);
            self.phase_s[3] += t0.elapsed().as_secs_f64();
        }
        Ok(())
    }

    /// Read the learner's metrics back (one download) and log them; stop on a non-finite value.
    fn log_learner(&mut self) -> Result<()> {
        let step = self.st.env_steps;
        let elapsed = self.started.elapsed().as_secs_f64().max(1e-9);
        let env_sps = (step - self.steps_at_start.0) as f64 / elapsed;
        let grad_sps = (self.learner.steps() - self.steps_at_start.1) as f64 / elapsed;
        self.logger.log(step, metrics::ENV_SPS, env_sps)?;
        self.logger.log(step, metrics::GRAD_SPS, grad_sps)?;
        if self.learner.steps() == 0 {
            return self.logger.flush();
        }
        let m = self.learner.metrics();
        let mut vals: Vec<(&str, f64)> = vec![
            (metrics::LOSS_Q, m.q_loss as f64),
            (metrics::LOSS_PI, m.pi_loss as f64),
            (metrics::ALPHA, m.alpha as f64),
            (metrics::Q_MEAN, m.q_mean as f64),
            (metrics::TARGET_MEAN, m.target_mean as f64),
        ];
        if let Some(v) = m.v_loss {
            vals.push((metrics::LOSS_V, v as f64));
        }
        if let Some(a) = m.alpha_loss {
            vals.push((metrics::LOSS_ALPHA, a as f64));
        }
        self.logger.log_all(step, &vals)?;
        self.logger.flush()?;
        if let Some((name, v)) = vals.iter().find(|(_, v)| !v.is_finite()) {
            bail!(
                "{name} became non-finite ({v}) at env step {step} (gradient step {}); stopping. \
                 The last good checkpoint in {} is untouched",
                m.step,
                self.run.path().display()
            );
        }
        Ok(())
    }

    /// Deterministic-policy evaluation: `eval_episodes` envs, one episode each.
    pub fn evaluate(&mut self) -> Result<(f64, f64)> {
        let (mean, std) = eval::evaluate(&mut self.learner, &mut self.eval_pool, &self.scale)?;
        let step = self.st.env_steps;
        self.logger.log(step, metrics::EVAL_RETURN_MEAN, mean)?;
        self.logger.log(step, metrics::EVAL_RETURN_STD, std)?;
        self.logger.flush()?;
        self.last_eval = Some((mean, std));
        Ok((mean, std))
    }

    /// Write the whole state atomically; refuses (keeping the old checkpoint) if any tensor is
    /// non-finite.
    pub fn checkpoint(&mut self) -> Result<()> {
        self.logger.sync()?;
        let dir = self.run.path().to_path_buf();
        let step = self.st.env_steps;
        let tensors = self.learner.state_tensors();
        if let Some((name, _, _)) = tensors.iter().find(|t| t.1.iter().any(|x| !x.is_finite())) {
            bail!(
                "parameter tensor {name} is non-finite at env step {step}; stopping without \
                 overwriting the last good checkpoint in {}",
                dir.display()
            );
        }
        // The replay first, under a new name; the checkpoint names it; then old replays go.
        let (rt, (head, len, pushed)) = self.replay.state_tensors(self.learner.backend());
        let get = |n: &str| &rt.iter().find(|t| t.0 == n).expect("replay tensor").1;
        let replay_name = format!("replay-{step}.bin");
        checkpoint::write_replay_file(
            &dir.join(&replay_name),
            &ReplayRef {
                obs_dim: self.replay.obs_dim(),
                act_dim: self.replay.act_dim(),
                capacity: self.replay.capacity() as u64,
                size: len as u64,
                cursor: head as u64,
                obs: get("replay.obs"),
                act: get("replay.act"),
                rew: get("replay.rew"),
                next_obs: get("replay.next_obs"),
                done: get("replay.terminated"),
            },
        )?;
        let meta = json!({
            "config": self.cfg,
            "loop": self.st,
            "learner": self.learner.state_scalars(),
            "pool": self.pool.save(),
            "eval_rngs": self.eval_pool.rngs(),
            "warmup_rng": self.warmup_rng,
            "replay": { "file": replay_name, "head": head, "len": len, "pushed": checkpoint::u64_value(pushed) },
            "logs": log_lines(&dir)?,
        });
        let refs: Vec<(&str, &[usize], &[f32])> =
            tensors.iter().map(|(n, d, s)| (n.as_str(), s.as_slice(), d.as_slice())).collect();
        checkpoint::save(&dir, &refs, &meta)?;
        // Only now is the previous replay file unreferenced.
        for e in std::fs::read_dir(&dir)? {
            let name = e?.file_name().to_string_lossy().to_string();
            if name.starts_with("replay-") && name.ends_with(".bin") && name != replay_name {
                std::fs::remove_file(dir.join(&name))?;
            }
        }
        self.checkpointed_at = Some(step);
        Ok(())
    }

    /// One line for the progress bar.
    pub fn status_line(&self) -> String {
        let elapsed = self.started.elapsed().as_secs_f64().max(1e-9);
        let env_sps = (self.st.env_steps - self.steps_at_start.0) as f64 / elapsed;
        let grad_sps = (self.learner.steps() - self.steps_at_start.1) as f64 / elapsed;
        let recent = if self.recent_returns.is_empty() {
            "-".to_string()
        } else {
            format!("{:.1}", self.recent_returns.iter().sum::<f64>() / self.recent_returns.len() as f64)
        };
        let eval = self.last_eval.map_or("-".to_string(), |(m, s)| format!("{m:.1}±{s:.1}"));
        format!("env {env_sps:.0}/s  grad {grad_sps:.0}/s  return {recent}  eval {eval}")
    }

    /// Where the loop's time went (share of wall-clock since this process started).
    pub fn time_split(&self) -> String {
        let total = self.started.elapsed().as_secs_f64().max(1e-9);
        let [a, e, s, u] = self.phase_s.map(|x| 100.0 * x / total);
        let other = (100.0 - a - e - s - u).max(0.0);
        format!(
            "time: act (upload, policy, download, GPU wait) {a:.1}%, env step {e:.1}%, store (replay upload) {s:.1}%, \
             gradient steps (record/submit) {u:.1}%, other (eval, logs, checkpoints) {other:.1}%"
        )
    }

    pub fn last_eval(&self) -> Option<(f64, f64)> {
        self.last_eval
    }
}

/// Everything a trainer needs besides the run directory and logger.
struct Parts<B: Backend> {
    learner: Learner<B>,
    replay: Replay<B>,
    pool: EnvPool,
    eval_pool: EnvPool,
}

impl<B: Backend> Parts<B> {
    fn build(backend: B, cfg: &TrainConfig, assets: &Assets) -> Result<Self> {
        let mut pc = PoolConfig::new(&cfg.env, cfg.num_envs, cfg.seed);
        pc.threads = cfg.threads;
        let pool = EnvPool::new(&pc, assets)?;
        let mut ec = PoolConfig::new(&cfg.env, cfg.eval_episodes, cfg.seed);
        ec.threads = cfg.threads;
        ec.stream_base = streams::EVAL_RESET;
        let eval_pool = EnvPool::new(&ec, assets)?;
        let learner = Learner::new(backend, cfg.learner.clone(), pool.obs_dim(), pool.act_dim(), cfg.seed)?;
        let replay = learner.new_replay();
        Ok(Self { learner, replay, pool, eval_pool })
    }

    /// Restore the learner, pools and replay from `ck` (of the run in `dir`, whose config is
    /// `cfg`); returns the loop counters and the warm-up RNG.
    fn load(&mut self, cfg: &TrainConfig, dir: &Path, ck: &checkpoint::Checkpoint) -> Result<(LoopState, Philox)> {
        let meta = &ck.meta;
        let field =
            |k: &str| meta.get(k).cloned().with_context(|| format!("{}: checkpoint lacks '{k}'", ck.path.display()));
        let saved_cfg: TrainConfig = serde_json::from_value(field("config")?)
            .with_context(|| format!("{}: checkpoint config", ck.path.display()))?;
        let mut want = saved_cfg.clone();
        want.total_steps = cfg.total_steps;
        want.out = cfg.out.clone();
        ensure!(
            want == *cfg,
            "{}: checkpoint config differs from the run's config.json in {}",
            ck.path.display(),
            config_diff(&want, cfg)
        );
        let st: LoopState = serde_json::from_value(field("loop")?)?;
        let scalars: LearnerScalars = serde_json::from_value(field("learner")?)?;
        let tensors: Vec<Tensor> =
            ck.tensors.iter().map(|t| (t.name.clone(), t.data.clone(), t.shape.clone())).collect();
        self.learner.load_state(&tensors, &scalars).with_context(|| format!("{}", ck.path.display()))?;
        let pool: PoolState = serde_json::from_value(field("pool")?)?;
        self.pool.restore(&pool)?;
        let eval_rngs: Vec<Philox> = serde_json::from_value(field("eval_rngs")?)?;
        ensure!(eval_rngs.len() == self.eval_pool.num_envs(), "checkpoint has {} eval envs", eval_rngs.len());
        for (i, r) in eval_rngs.into_iter().enumerate() {
            self.eval_pool.env_mut(i).set_rng(r);
        }
        let warmup_rng: Philox = serde_json::from_value(field("warmup_rng")?)?;
        let r = field("replay")?;
        let file = r["file"].as_str().context("checkpoint replay.file")?.to_string();
        let data = checkpoint::read_replay_file(&dir.join(&file))?;
        data.check_layout(self.replay.obs_dim(), self.replay.act_dim(), self.replay.capacity() as u64)?;
        let len = r["len"].as_u64().context("replay.len")? as usize;
        let head = r["head"].as_u64().context("replay.head")? as usize;
        let pushed = checkpoint::meta_u64(&r, "/pushed")?;
        ensure!(data.size as usize == len && data.cursor as usize == head, "{file} does not match the checkpoint");
        let (o, a) = (self.replay.obs_dim(), self.replay.act_dim());
        let rt: Vec<Tensor> = vec![
            ("replay.obs".into(), data.obs, vec![len, o]),
            ("replay.act".into(), data.act, vec![len, a]),
            ("replay.rew".into(), data.rew, vec![len]),
            ("replay.next_obs".into(), data.next_obs, vec![len, o]),
            ("replay.terminated".into(), data.done, vec![len]),
        ];
        self.replay.load_state(self.learner.backend(), &rt, (head, len, pushed))?;
        Ok((st, warmup_rng))
    }

    fn into_trainer(self, cfg: TrainConfig, run: RunDir, logger: Logger) -> Trainer<B> {
        let (n, a, o) = (self.pool.num_envs(), self.pool.act_dim(), self.pool.obs_dim());
        let scale = ActionScale::of(&self.pool);
        let warmup_rng = Philox::new(cfg.seed, streams::WARMUP_ACTIONS);
        Trainer {
            learner: self.learner,
            replay: self.replay,
            pool: self.pool,
            eval_pool: self.eval_pool,
            scale,
            warmup_rng,
            st: LoopState::default(),
            logger,
            run,
            act: vec![0.0; n * a],
            env_act: vec![0.0; n * a],
            prev_obs: vec![0.0; n * o],
            next_obs: vec![0.0; n * o],
            rew: vec![0.0; n],
            recent_returns: VecDeque::new(),
            last_eval: None,
            started: Instant::now(),
            phase_s: [0.0; 4],
            steps_at_start: (0, 0),
            checkpointed_at: None,
            cfg,
        }
    }
}

/// The number of lines of each log file of `dir` (what a checkpoint written now covers; lines,
/// not bytes, so the checkpoint does not depend on the wall-clock values in `perf.csv`).
fn log_lines(dir: &Path) -> Result<Value> {
    let mut m = serde_json::Map::new();
    for name in [metrics::SCALARS_CSV, metrics::SCALARS_JSONL, metrics::PERF_CSV] {
        let path = dir.join(name);
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        m.insert(name.to_string(), json!(bytes.iter().filter(|&&b| b == b'\n').count()));
    }
    Ok(Value::Object(m))
}

/// Cut each log of `dir` back to the lines the checkpoint recorded (`meta.logs`): what was
/// logged after it (the end-of-run losses and evaluation, or the lines before a crash) goes, and
/// the resumed run writes it again. Anything else (checkpoints without the record) is left to
/// [`Logger::resume_at`]'s cut by step.
fn truncate_logs(dir: &Path, meta: &Value) -> Result<()> {
    use std::io::Write;
    for name in [metrics::SCALARS_CSV, metrics::SCALARS_JSONL, metrics::PERF_CSV] {
        let Some(lines) = meta.get("logs").and_then(|l| l.get(name)).and_then(Value::as_u64) else { continue };
        let path = dir.join(name);
        let Ok(bytes) = std::fs::read(&path) else { continue };
        // The offset just past the `lines`-th newline (None: the file has fewer lines).
        let keep = if lines == 0 {
            Some(0)
        } else {
            bytes.iter().enumerate().filter(|(_, b)| **b == b'\n').nth(lines as usize - 1).map(|(i, _)| i + 1)
        };
        if let Some(keep) = keep.filter(|&k| k < bytes.len()) {
            checkpoint::atomic_write(&path, |w| w.write_all(&bytes[..keep]))?;
        }
    }
    Ok(())
}

/// The settings where the checkpoint's config `saved` and config.json's `current` differ, as
/// `path (checkpoint a, config.json b)`, comma-separated.
fn config_diff(saved: &TrainConfig, current: &TrainConfig) -> String {
    fn walk(path: &str, a: &Value, b: &Value, out: &mut Vec<String>) {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                for k in keys {
                    let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                    walk(&p, x.get(k).unwrap_or(&Value::Null), y.get(k).unwrap_or(&Value::Null), out);
                }
            }
            _ if a != b => out.push(format!("{path} (checkpoint {a}, config.json {b})")),
            _ => {}
        }
    }
    let mut out = Vec::new();
    let v = |c: &TrainConfig| serde_json::to_value(c).unwrap_or(Value::Null);
    walk("", &v(saved), &v(current), &mut out);
    if out.is_empty() { "a value that serializes the same".into() } else { out.join(", ") }
}
