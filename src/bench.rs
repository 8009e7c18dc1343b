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
    let t = Instant::now();
    for s in 0..steps {
        pool.step(&acts[s % acts.len()])?;
    }
    let pool_s = t.elapsed().as_secs_f64();
    pool.raw_bound(&acts, 8)?;
    let t = Instant::now();
    let done = pool.raw_bound(&acts, steps)?;
    let raw_s = t.elapsed().as_secs_f64();
    let n = pool.num_envs() as f64;
    Ok(EnvBench {
        env_id: pool.task().spec().id.to_string(),
        num_envs: pool.num_envs(),
        threads: pool.threads(),
        steps,
        pool_sps: n * steps as f64 / pool_s,
        raw_sps: done as f64 / raw_s,
    })
}
