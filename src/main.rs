//! The `asac-gpu` command line. Every subcommand's flags and defaults are declared here once;
//! the work is done by library modules.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

use asac_gpu::envs::{self, assets::Assets, pool};

#[derive(Parser)]
#[command(name = "asac-gpu", version, about = "Averaged-SAC / SAC trainer for the Gymnasium-v5 MuJoCo tasks")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args, Clone)]
struct AssetsArg {
    /// Directory with the Gymnasium 1.4.0 MJCF files (default: $ASAC_ASSETS, then .deps/assets).
    #[arg(long, global = true)]
    assets: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Cmd {
    /// List the tasks: id, observation and action dims, dt, action bounds.
    Envs(AssetsArg),
    /// Env-pool throughput against the raw mj_step bound, measured in the same process.
    BenchEnv {
        /// Gymnasium id of the task.
        #[arg(long, default_value = "Hopper-v5")]
        env: String,
        /// Number of envs stepped in lockstep.
        #[arg(long, default_value_t = 64)]
        num_envs: usize,
        /// Worker threads (default: the machine's cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Lockstep steps to time.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        #[command(flatten)]
        assets: AssetsArg,
    },
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Envs(a) => {
            let assets = Assets::resolve(a.assets.as_deref())?;
            println!("{:<28} {:>7} {:>7} {:>7}  action bounds", "id", "obs", "act", "dt");
            for t in envs::REGISTRY {
                let model = envs::load_model(*t, &assets)?;
                let env = envs::Env::new(*t, model, asac_gpu::rng::Philox::new(0, 0));
                let (lo, hi) = env.ctrl_range();
                let bounds = if lo.iter().all(|x| *x == lo[0]) && hi.iter().all(|x| *x == hi[0]) {
                    format!("[{}, {}]^{}", lo[0], hi[0], lo.len())
                } else {
                    format!("{lo:?} .. {hi:?}")
                };
                let s = t.spec();
                println!("{:<28} {:>7} {:>7} {:>7}  {bounds}", s.id, s.obs_dim, s.act_dim, env.dt());
            }
            Ok(())
        }
        Cmd::BenchEnv { env, num_envs, threads, steps, assets } => {
            let assets = Assets::resolve(assets.assets.as_deref())?;
            let mut cfg = pool::PoolConfig::new(&env, num_envs, 0);
            cfg.threads = threads;
            let mut p = pool::EnvPool::new(&cfg, &assets)?;
            let b = asac_gpu::bench::bench_env(&mut p, steps)?;
            println!(
                "{}: {} envs, {} threads, {} steps: pool {:.0} env-steps/s, raw mj_step bound {:.0} env-steps/s, ratio {:.3}",
                b.env_id,
                b.num_envs,
                b.threads,
                b.steps,
                b.pool_sps,
                b.raw_sps,
                b.ratio()
            );
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
