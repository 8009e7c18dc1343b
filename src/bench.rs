//! Throughput measurements shared by the `bench-env` command and the criterion benches.
//! Benchmarks report ratios against a baseline measured in the same process.

use std::time::Instant;

use anyhow::Result;

use crate::envs::pool::EnvPool;
use crate::rng::Philox;

/// Distinct random action batches cycled through by the benchmark (uniform in the bounds).
pub fn random_action_sets(pool: &EnvPool, sets: usize, seed: u64) -> Vec<Vec<f32>> {
    let (lo, hi) = {
        let (lo, hi) = pool.env(0).ctrl_range();
        (lo.to_vec(), hi.to_vec())
    };
    let (n, a) = (pool.num_envs(), pool.act_dim());
    let mut rng = Philox::new(seed, crate::rng::streams::WARMUP_ACTIONS);
    (0..sets)
        .map(|_| (0..n * a).map(|k| (lo[k % a] + (hi[k % a] - lo[k % a]) * rng.uniform_f64()) as f32).collect())
        .collect()
}

/// One `bench-env` measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EnvBench {
    pub env_id: String,
    pub num_envs: usize,
    pub threads: usize,
    pub steps: usize,
    /// Env-steps/s of the pool (physics + observation + reward + auto-reset).
    pub pool_sps: f64,
    /// Env-steps/s of plain `mj_step × frame_skip` on the same threads and partition.
    pub raw_sps: f64,
    /// Mean episode length in the pool run (the raw loop's restore period), if any ended.
    pub mean_episode: Option<usize>,
}

impl EnvBench {
    pub fn ratio(&self) -> f64 {
        self.pool_sps / self.raw_sps
    }
}

/// Time `steps` lockstep pool steps, then the raw bound for the same number of steps.
pub fn bench_env(pool: &mut EnvPool, steps: usize) -> Result<EnvBench> {
    let acts = random_action_sets(pool, 16, 0);
    for a in acts.iter().take(8) {
        pool.step(a)?; // warm-up: thread pool, caches
    }
    let (mut episodes, mut ep_steps) = (0u64, 0u64);
    let t = Instant::now();
    for s in 0..steps {
        pool.step(&acts[s % acts.len()])?;
        for f in pool.finished() {
            episodes += 1;
            ep_steps += f.len as u64;
        }
    }
    let pool_s = t.elapsed().as_secs_f64();
    // The raw loop restores its start states as often as the pool's episodes ended.
    let mean_episode = (episodes > 0).then(|| (ep_steps as f64 / episodes as f64).round() as usize);
    pool.raw_bound(&acts, 8, mean_episode)?;
    let t = Instant::now();
    let done = pool.raw_bound(&acts, steps, mean_episode)?;
    let raw_s = t.elapsed().as_secs_f64();
    let n = pool.num_envs() as f64;
    Ok(EnvBench {
        env_id: pool.task().spec().id.to_string(),
        num_envs: pool.num_envs(),
        threads: pool.threads(),
        steps,
        pool_sps: n * steps as f64 / pool_s,
        raw_sps: done as f64 / raw_s,
        mean_episode,
    })
}

/// One `bench-update` measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct UpdateBench {
    /// Gradient steps per second (wall clock, recorded work completed; the best run).
    pub steps_per_s: f64,
    /// Host time spent recording (inside `Learner::update`) per step, in µs.
    pub host_us_per_step: f64,
    /// Device dispatches per gradient step (GPU backends).
    pub dispatches_per_step: Option<f64>,
    /// Per-kernel device time per step, `(kernel, dispatches per step, µs per step)`, largest
    /// first, when the backend profiles (`ASAC_PROFILE=1` or `=span` on wgpu; timings then include the
    /// profiler's stalls, so `steps_per_s` is not the unprofiled rate).
    pub profile: Option<Vec<(String, f64, f64)>>,
    /// The host's time per step in handing the recorded work to the device, by phase
    /// (`Backend::submit_times`; µs per step, the mean over every timed run), where the backend
    /// reports it: part of `host_us_per_step`.
    pub submit_us: Option<Vec<(&'static str, f64)>>,
}

/// Gradient steps/s of one learner configuration on random replay data (`obs_dim`, `act_dim`),
/// after max(5, K) untimed steps that fill the snapshot ring (one push per step), so that every
/// timed step averages K sets; the timed steps then push a snapshot every
/// `cfg.snapshot_interval` steps, as training does. The best of `reps` runs of `steps` timed
/// steps, in chunks of 50 per `update` call.
pub fn bench_update<B: crate::backend::Backend>(
    backend: B,
    cfg: crate::learner::LearnerConfig,
    obs_dim: usize,
    act_dim: usize,
    steps: usize,
    reps: usize,
) -> Result<UpdateBench> {
    let mut cfg = cfg;
    cfg.replay_capacity = cfg.replay_capacity.min(100_000);
    cfg.validate()?; // as given: the warm-up below overrides the snapshot interval
    let (interval, warm) = (cfg.snapshot_interval, cfg.k.max(5));
    cfg.snapshot_interval = 1;
    let mut learner = crate::learner::Learner::new(backend, cfg, obs_dim, act_dim, 0)?;
    let mut replay = learner.new_replay();
    let rows = 20_000.min(replay.capacity());
    let mut rng = Philox::new(1, 0);
    let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.uniform_f32() * 2.0 - 1.0).collect() };
    let (obs, act, rew, next) = (draw(rows * obs_dim), draw(rows * act_dim), draw(rows), draw(rows * obs_dim));
    let term: Vec<bool> = (0..rows).map(|i| i % 97 == 0).collect();
    replay.push(learner.backend(), &obs, &act, &rew, &next, &term);
    learner.update(&replay, warm);
    anyhow::ensure!(learner.snapshots_held() + 1 == learner.cfg.k, "bench-update: the warm-up did not fill the ring");
    learner.cfg.snapshot_interval = interval;
    let mut m = learner.metrics(); // warm-up done on the device too
    let chunk = 50;
    let d0 = learner.backend().dispatch_count();
    learner.backend().profile_reset();
    // Best of `reps` timed runs (as the JAX anchor reports its best of 3): on a shared VM the
    // slower runs measure the neighbours.
    let (mut best_sps, mut best_host, mut done) = (0.0f64, f64::INFINITY, 0);
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        let mut host = 0.0;
        let mut rep_done = 0;
        while rep_done < steps {
            let k = chunk.min(steps - rep_done);
            let h = Instant::now();
            learner.update(&replay, k);
            host += h.elapsed().as_secs_f64();
            rep_done += k;
        }
        m = learner.metrics(); // forces completion on asynchronous backends
        let wall = t.elapsed().as_secs_f64();
        done += rep_done;
        if rep_done as f64 / wall > best_sps {
            best_sps = rep_done as f64 / wall;
            best_host = 1e6 * host / rep_done as f64;
        }
    }
    anyhow::ensure!(m.q_loss.is_finite(), "bench-update: the loss became non-finite");
    let d1 = learner.backend().dispatch_count();
    let profile = learner
        .backend()
        .profile_report()
        .map(|v| v.into_iter().map(|(k, n, t)| (k, n as f64 / done as f64, t / done as f64)).collect());
    let submit_us =
        learner.backend().submit_times().map(|v| v.into_iter().map(|(k, t)| (k, t / done as f64)).collect());
    Ok(UpdateBench {
        profile,
        submit_us,
        steps_per_s: best_sps,
        host_us_per_step: best_host,
        dispatches_per_step: d0.zip(d1).map(|(a, b)| (b - a) as f64 / done as f64),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::cpu::CpuBackend;
    use crate::learner::LearnerConfig;

    /// The warm-up fills the ring whatever the interval of the timed steps, so every timed step
    /// averages K sets (the function refuses to measure otherwise).
    #[test]
    fn bench_update_fills_the_ring_in_the_warm_up() {
        for (k, interval) in [(1, 1000), (4, 1000), (12, 1), (12, 1000)] {
            let cfg = LearnerConfig {
                k,
                batch_size: 8,
                hidden: vec![8, 8],
                snapshot_interval: interval,
                ..Default::default()
            };
            let r = bench_update(CpuBackend::new(), cfg, 3, 2, 6, 1).unwrap();
            assert!(r.steps_per_s > 0.0 && r.host_us_per_step > 0.0, "K={k}: {r:?}");
        }
        let bad = LearnerConfig { snapshot_interval: 0, ..Default::default() };
        let e = bench_update(CpuBackend::new(), bad, 3, 2, 6, 1).unwrap_err().to_string();
        assert!(e.contains("snapshot_interval"), "{e}");
    }
}
