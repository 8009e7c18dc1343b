//! Evaluation: the deterministic policy `tanh(μ)` on a separate env pool, one episode per env,
//! all envs in lockstep (an env whose episode ended keeps stepping; only its first episode counts).

use anyhow::Result;

use crate::backend::Backend;
use crate::envs::pool::EnvPool;
use crate::learner::Learner;
use crate::train::ActionScale;

/// Mean and (population) standard deviation of the episode returns, one per env of `pool`.
pub fn evaluate<B: Backend>(learner: &mut Learner<B>, pool: &mut EnvPool, scale: &ActionScale) -> Result<(f64, f64)> {
    let n = pool.num_envs();
    pool.reset_all();
    let mut returns: Vec<Option<f64>> = vec![None; n];
    let mut env_act = vec![0.0f32; n * pool.act_dim()];
    while returns.iter().any(Option::is_none) {
        let act = learner.act(pool.obs(), true);
        scale.apply(&act, &mut env_act);
        pool.step(&env_act)?;
        for f in pool.finished() {
            returns[f.env].get_or_insert(f.ret);
        }
    }
    let r: Vec<f64> = returns.into_iter().map(|x| x.expect("every env finished")).collect();
    let mean = r.iter().sum::<f64>() / n as f64;
    let var = r.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
    Ok((mean, var.sqrt()))
}

/// Evaluate the checkpoint of the run in `dir`: (mean, std, episodes).
pub fn evaluate_checkpoint<B: Backend>(
    backend: B,
    dir: &std::path::Path,
    episodes: Option<usize>,
    assets: &crate::envs::assets::Assets,
) -> Result<(f64, f64, usize)> {
    use anyhow::Context;
    let run = crate::rundir::RunDir::resume(dir)?;
    let file: crate::train::RunFile = serde_json::from_value(run.config().clone())
        .with_context(|| format!("{}: config.json is not an asac-gpu run config", dir.display()))?;
    let cfg = file.config;
    let ck = crate::checkpoint::load(dir)?;
    let scalars: crate::learner::LearnerScalars = serde_json::from_value(
        ck.meta
            .get("learner")
            .cloned()
            .with_context(|| format!("{}: checkpoint lacks 'learner'", ck.path.display()))?,
    )?;
    let n = episodes.unwrap_or(cfg.eval_episodes);
    anyhow::ensure!(n >= 1, "--episodes must be at least 1");
    let mut pc = crate::envs::pool::PoolConfig::new(&cfg.env, n, cfg.seed);
    pc.threads = cfg.threads;
    pc.stream_base = crate::rng::streams::EVAL_RESET;
    let mut pool = EnvPool::new(&pc, assets)?;
    let mut learner = Learner::new(backend, cfg.learner.clone(), pool.obs_dim(), pool.act_dim(), cfg.seed)?;
    let tensors: Vec<crate::learner::Tensor> =
        ck.tensors.iter().map(|t| (t.name.clone(), t.data.clone(), t.shape.clone())).collect();
    learner.load_state(&tensors, &scalars).with_context(|| format!("{}", ck.path.display()))?;
    let scale = ActionScale::of(&pool);
    let (m, s) = evaluate(&mut learner, &mut pool, &scale)?;
    Ok((m, s, n))
}
