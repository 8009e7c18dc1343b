//! The `asac-gpu` command line. Every subcommand's flags and defaults are declared here once;
//! the work is done by library modules.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::parser::ValueSource;
use clap::{ArgMatches, CommandFactory, FromArgMatches, Parser, Subcommand};

use asac_gpu::backend::Backend;
use asac_gpu::backend::cpu::CpuBackend;
use asac_gpu::backend::wgpu::{WgpuBackend, WgpuOptions};
use asac_gpu::envs::{self, assets::Assets, pool};
use asac_gpu::learner::{AlphaMode, LearnerConfig, SnapshotSource, Variant};
use asac_gpu::train::{BackendChoice, Schedule, TrainConfig, Trainer};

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

/// The learner's algorithm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Algo {
    /// Averaged-SAC on SAC-v1 (V network; the paper). `--k 1` is plain SAC.
    Asac,
    /// SAC-v2 (twin target Q, learned α), averaged over K twin-target sets.
    SacV2,
}

fn td() -> TrainConfig {
    TrainConfig::default()
}
fn ld() -> LearnerConfig {
    LearnerConfig::default()
}

/// `asac-gpu train` flags. Defaults come from `TrainConfig::default()` and
/// `LearnerConfig::default()` (the one place each is set).
#[derive(clap::Args)]
struct TrainArgs {
    /// Gymnasium id of the task (see `asac-gpu envs`).
    #[arg(long, default_value_t = td().env)]
    env: String,
    /// Envs stepped in lockstep; each vector step adds this many transitions.
    #[arg(long, default_value_t = td().num_envs)]
    num_envs: usize,
    /// Env-pool worker threads (default: the machine's cores; results do not depend on it).
    #[arg(long)]
    threads: Option<usize>,
    /// Algorithm.
    #[arg(long, value_enum, default_value_t = Algo::Asac)]
    algo: Algo,
    /// K: target parameter sets averaged (current target + K−1 snapshots); 1 = plain SAC.
    #[arg(long, default_value_t = ld().k)]
    k: usize,
    /// Gradient steps between snapshot pushes.
    #[arg(long, default_value_t = ld().snapshot_interval)]
    snapshot_interval: u64,
    /// What a snapshot copies.
    #[arg(long, value_enum, default_value = "target")]
    snapshot_source: SnapshotSourceArg,
    /// Env transitions to collect.
    #[arg(long, default_value_t = td().total_steps)]
    total_steps: u64,
    /// Seed of every random draw.
    #[arg(long, default_value_t = td().seed)]
    seed: u64,
    /// Backend of the network math.
    #[arg(long, value_enum, default_value_t = td().backend)]
    backend: BackendChoice,
    /// wgpu adapter to use (case-insensitive substring of its name; see `asac-gpu info`).
    #[arg(long)]
    adapter: Option<String>,
    /// When gradient steps happen.
    #[arg(long, value_enum, default_value_t = td().schedule)]
    schedule: Schedule,
    /// U: gradient steps per env transition (`--schedule step`).
    #[arg(long, default_value_t = td().updates_per_step)]
    updates_per_step: usize,
    /// Transitions of uniform random actions before learning starts.
    #[arg(long, default_value_t = td().warmup_steps)]
    warmup_steps: u64,
    /// Minibatch size.
    #[arg(long, default_value_t = ld().batch_size)]
    batch_size: usize,
    /// Adam learning rate of every network.
    #[arg(long, default_value_t = ld().lr)]
    lr: f64,
    /// Discount γ.
    #[arg(long, default_value_t = ld().gamma)]
    gamma: f64,
    /// Polyak coefficient τ.
    #[arg(long, default_value_t = ld().tau)]
    tau: f64,
    /// Temperature α: a number (fixed) or `auto` (learned; the default for sac-v2).
    #[arg(long)]
    alpha: Option<String>,
    /// Hidden layer widths, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = ld().hidden)]
    hidden: Vec<usize>,
    /// Replay capacity in transitions.
    #[arg(long, default_value_t = ld().replay_capacity)]
    replay_capacity: usize,
    /// Evaluate every this many env steps (0: only at the end).
    #[arg(long, default_value_t = td().eval_every)]
    eval_every: u64,
    /// Deterministic episodes per evaluation.
    #[arg(long, default_value_t = td().eval_episodes)]
    eval_episodes: usize,
    /// Log learner losses every this many env steps.
    #[arg(long, default_value_t = td().log_every)]
    log_every: u64,
    /// Checkpoint every this many env steps (0: only at the end).
    #[arg(long, default_value_t = td().checkpoint_every)]
    checkpoint_every: u64,
    /// Stop early once an evaluation's mean return reaches this.
    #[arg(long)]
    stop_at_return: Option<f64>,
    /// Run directory (default: runs/<env>-<algo>-k<K>-s<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this directory from its checkpoint (only --total-steps, --threads,
    /// --backend and --adapter may be given with it).
    #[arg(long)]
    resume: Option<PathBuf>,
    #[command(flatten)]
    assets: AssetsArg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum SnapshotSourceArg {
    Target,
    Online,
}

impl TrainArgs {
    fn config(&self) -> Result<TrainConfig> {
        let mut l = match self.algo {
            Algo::Asac => LearnerConfig::default(),
            Algo::SacV2 => LearnerConfig::sac_v2(),
        };
        l.k = self.k;
        l.snapshot_interval = self.snapshot_interval;
        l.snapshot_source = match self.snapshot_source {
            SnapshotSourceArg::Target => SnapshotSource::Target,
            SnapshotSourceArg::Online => SnapshotSource::Online,
        };
        l.batch_size = self.batch_size;
        l.lr = self.lr;
        l.gamma = self.gamma;
        l.tau = self.tau;
        l.hidden = self.hidden.clone();
        l.replay_capacity = self.replay_capacity;
        match self.alpha.as_deref() {
            None => {}
            Some("auto") => l.alpha_mode = AlphaMode::Auto,
            Some(x) => match x.parse::<f64>() {
                Ok(a) if a > 0.0 && a.is_finite() => {
                    l.alpha = a;
                    l.alpha_mode = AlphaMode::Fixed;
                }
                _ => bail!("--alpha must be a positive number or 'auto', got '{x}'"),
            },
        }
        let algo = if l.variant == Variant::V1 { "asac" } else { "sac-v2" };
        let out = self
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("runs/{}-{algo}-k{}-s{}", self.env, self.k, self.seed)));
        let cfg = TrainConfig {
            env: self.env.clone(),
            num_envs: self.num_envs,
            threads: self.threads,
            total_steps: self.total_steps,
            seed: self.seed,
            backend: self.backend,
            schedule: self.schedule,
            updates_per_step: self.updates_per_step,
            warmup_steps: self.warmup_steps,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            log_every: self.log_every,
            checkpoint_every: self.checkpoint_every,
            stop_at_return: self.stop_at_return,
            out,
            learner: l,
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Flags that may accompany `--resume` (everything else comes from the run's config.json).
const RESUME_FLAGS: &[&str] = &["resume", "total_steps", "threads", "backend", "adapter", "assets"];

#[derive(Subcommand)]
#[allow(clippy::large_enum_variant)] // parsed once per process
enum Cmd {
    /// Train an agent; prints and saves the resolved config, logs, checkpoints.
    Train(TrainArgs),
    /// Evaluate a run's checkpoint with the deterministic policy: mean ± std of the returns.
    Eval {
        /// The run directory (holding config.json and checkpoint.safetensors).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Episodes (default: the run's --eval-episodes).
        #[arg(long)]
        episodes: Option<usize>,
        #[command(flatten)]
        assets: AssetsArg,
    },
    /// List the wgpu adapters.
    Info,
    /// Gradient steps/s of the learner on random data (one backend, one configuration).
    BenchUpdate {
        #[arg(long, value_enum, default_value_t = BackendChoice::Cpu)]
        backend: BackendChoice,
        #[arg(long)]
        adapter: Option<String>,
        #[arg(long, default_value_t = ld().batch_size)]
        batch_size: usize,
        #[arg(long, value_delimiter = ',', default_values_t = ld().hidden)]
        hidden: Vec<usize>,
        /// K values to measure, comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = vec![ld().k])]
        k: Vec<usize>,
        #[arg(long, value_enum, default_value_t = Algo::Asac)]
        algo: Algo,
        /// Observation and action dims (default: Hopper-v5's).
        #[arg(long, default_value_t = 11)]
        obs_dim: usize,
        #[arg(long, default_value_t = 3)]
        act_dim: usize,
        /// Timed gradient steps per run.
        #[arg(long, default_value_t = 500)]
        steps: usize,
        /// Timed runs per configuration; the best is reported (as the JAX anchor does).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Gradient steps between snapshot pushes in the timed steps, as in training (the ring is
        /// filled during the warm-up either way); 1 measures a push on every step.
        #[arg(long, default_value_t = ld().snapshot_interval)]
        snapshot_interval: u64,
        /// wgpu: record the simple unfused dispatch chains (tiled GEMMs, tree reductions, no
        /// fused ops) instead of the fused kernels — the before/after of benches/NOTES.md.
        #[arg(long)]
        unfused: bool,
    },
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

/// The backend `--backend` asks for, after `auto` is decided.
enum Resolved {
    Cpu,
    Wgpu(asac_gpu::gpu::GpuOptions),
}

fn resolve_backend(choice: BackendChoice, adapter: Option<&str>) -> Resolved {
    let opts = |require_hardware| asac_gpu::gpu::GpuOptions {
        adapter: adapter.map(str::to_string),
        require_hardware,
        // Our own shaders, index-checked by the test suite (which compiles them with all checks).
        shader_checks: asac_gpu::gpu::ShaderChecks::Off,
        ..Default::default()
    };
    match choice {
        BackendChoice::Cpu => Resolved::Cpu,
        BackendChoice::Wgpu => Resolved::Wgpu(opts(false)),
        BackendChoice::Auto => {
            let hw = asac_gpu::gpu::context::adapters(None).into_iter().find(|a| !a.software);
            match hw {
                Some(a) => {
                    eprintln!("backend: auto → wgpu (hardware adapter {})", a.name);
                    Resolved::Wgpu(opts(true))
                }
                None => {
                    eprintln!("backend: auto → cpu (no hardware wgpu adapter; see `asac-gpu info`)");
                    Resolved::Cpu
                }
            }
        }
    }
}

/// Run `$body` with `$b` bound to the backend `--backend` selects.
macro_rules! with_backend {
    ($choice:expr, $adapter:expr, |$b:ident| $body:expr) => {
        with_backend!($choice, $adapter, WgpuOptions::default(), |$b| $body)
    };
    ($choice:expr, $adapter:expr, $wopts:expr, |$b:ident| $body:expr) => {
        match resolve_backend($choice, $adapter) {
            Resolved::Cpu => {
                let $b = CpuBackend::new();
                $body
            }
            Resolved::Wgpu(opts) => {
                let $b = WgpuBackend::open(&opts, $wopts).map_err(anyhow::Error::from)?;
                eprintln!("backend: {}", $b.name());
                $body
            }
        }
    };
}

fn train(args: TrainArgs, m: &ArgMatches) -> Result<()> {
    let assets = Assets::resolve(args.assets.assets.as_deref())?;
    if let Some(dir) = &args.resume {
        let extra: Vec<String> = m
            .ids()
            .map(|id| id.as_str().to_string())
            .filter(|id| m.value_source(id) == Some(ValueSource::CommandLine) && !RESUME_FLAGS.contains(&id.as_str()))
            .collect();
        if !extra.is_empty() {
            bail!(
                "--resume continues the saved config of {}; these flags cannot change it: --{}",
                dir.display(),
                extra.join(", --").replace('_', "-")
            );
        }
        let total = (m.value_source("total_steps") == Some(ValueSource::CommandLine)).then_some(args.total_steps);
        let adapter = args.adapter.clone();
        // The run's saved backend unless --backend is given (a CPU run must not continue on
        // wgpu just because the flag's default is `auto`). Where there is no readable run
        // config, Trainer::resume fails with the reason; the CPU backend spares probing adapters.
        let choice = if m.value_source("backend") == Some(ValueSource::CommandLine) {
            args.backend
        } else {
            saved_backend(dir).unwrap_or(BackendChoice::Cpu)
        };
        return with_backend!(choice, adapter.as_deref(), |b| {
            let mut t = Trainer::resume(b, dir, total, &assets)?;
            if args.threads.is_some() {
                eprintln!("note: --threads does not change results; the saved value is kept in config.json");
            }
            eprintln!("resuming {} at env step {}", dir.display(), t.env_steps());
            drive(&mut t)
        });
    }
    let cfg = args.config()?;
    with_backend!(cfg.backend, args.adapter.as_deref(), |b| {
        let mut t = Trainer::create(b, cfg, &assets)?;
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "config": t.cfg,
                "versions": asac_gpu::rundir::versions(&t.learner.backend().name()).to_json(),
            }))?
        );
        drive(&mut t)
    })
}

/// The `backend` of the run config saved in `dir`, if it can be read.
fn saved_backend(dir: &std::path::Path) -> Option<BackendChoice> {
    let run = asac_gpu::rundir::RunDir::resume(dir).ok()?;
    serde_json::from_value(run.config().get("config")?.get("backend")?.clone()).ok()
}

fn drive<B: Backend>(t: &mut Trainer<B>) -> Result<()> {
    let bar = indicatif::ProgressBar::new(t.cfg.total_steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} env steps {elapsed_precise}<{eta_precise} {msg}")
            .expect("static template"),
    );
    bar.set_position(t.env_steps());
    let r = t.run(|t| {
        bar.set_position(t.env_steps());
        bar.set_message(t.status_line());
    });
    bar.finish();
    r?;
    eprintln!("{}", t.time_split());
    eprintln!("{}", t.status_line());
    if let Some((m, s)) = t.last_eval() {
        println!("final eval return {m:.2} ± {s:.2} at env step {} ({})", t.env_steps(), t.run_dir().display());
    }
    Ok(())
}

fn run(cli: Cli, m: &ArgMatches) -> Result<()> {
    match cli.cmd {
        Cmd::Train(args) => train(args, m.subcommand_matches("train").expect("train matches")),
        Cmd::Eval { checkpoint, episodes, assets } => {
            let assets = Assets::resolve(assets.assets.as_deref())?;
            let (mean, std, n) =
                asac_gpu::train::eval::evaluate_checkpoint(CpuBackend::new(), &checkpoint, episodes, &assets)?;
            println!("{}: eval return {mean:.2} ± {std:.2} over {n} episodes", checkpoint.display());
            Ok(())
        }
        Cmd::Info => {
            let list = asac_gpu::gpu::context::adapters(None);
            if list.is_empty() {
                println!("no wgpu adapters found (install a Vulkan driver; tools/setup.sh installs lavapipe as root)");
            }
            for a in list {
                println!(
                    "{} | {:?} | {:?} | driver {} {}{}",
                    a.name,
                    a.backend,
                    a.device_type,
                    a.driver,
                    a.driver_info,
                    if a.software { " | software" } else { "" }
                );
                if let Some(caps) = &a.caps {
                    println!("    {caps}");
                }
            }
            Ok(())
        }
        Cmd::BenchUpdate {
            backend,
            adapter,
            batch_size,
            hidden,
            k,
            algo,
            obs_dim,
            act_dim,
            steps,
            reps,
            snapshot_interval,
            unfused,
        } => {
            let profiling = asac_gpu::gpu::context::profile_mode()?.is_some();
            for &kk in &k {
                let mut cfg = match algo {
                    Algo::Asac => LearnerConfig::default(),
                    Algo::SacV2 => LearnerConfig::sac_v2(),
                };
                cfg.k = kk;
                cfg.batch_size = batch_size;
                cfg.hidden = hidden.clone();
                cfg.snapshot_interval = snapshot_interval;
                let wopts = WgpuOptions { fuse: !unfused, ..WgpuOptions::default() };
                let (name, r) = with_backend!(backend, adapter.as_deref(), wopts, |b| {
                    let name = b.name();
                    (name, asac_gpu::bench::bench_update(b, cfg, obs_dim, act_dim, steps, reps)?)
                });
                let disp = r.dispatches_per_step.map_or(String::new(), |d| format!(", {d:.1} dispatches/step"));
                println!(
                    "bench-update {name}: {algo:?} batch {batch_size} hidden {hidden:?} K={kk}{}: {:.1} gradient steps/s \
                     (host {:.1} µs/step{disp})",
                    if unfused { " unfused" } else { "" },
                    r.steps_per_s,
                    r.host_us_per_step
                );
                if let Some(split) = &r.submit_us {
                    let parts: Vec<String> = split.iter().map(|(k, t)| format!("{k} {t:.1} µs")).collect();
                    println!(
                        "  host per step, handing the work to the device (mean of the runs): {}",
                        parts.join(", ")
                    );
                }
                let mode = std::env::var("ASAC_PROFILE").unwrap_or_default();
                if r.profile.is_none() && profiling {
                    // (A benchmark asked for device times and must not take their absence for
                    // an unprofiled run it meant to compare.)
                    eprintln!(
                        "note: ASAC_PROFILE={mode} gave no device times: {name} offers no timestamp queries \
                         inside passes (the wgpu backend on an adapter with TIMESTAMP_QUERY_INSIDE_PASSES does)"
                    );
                }
                if let Some(prof) = &r.profile {
                    let total: f64 = prof.iter().map(|p| p.2).sum();
                    println!(
                        "  device time per step (ASAC_PROFILE={mode}): {total:.1} µs over {} kernel kinds",
                        prof.len()
                    );
                    for (k, n, t) in prof {
                        println!("  {t:9.2} µs {:5.1}%  {n:5.2}×  {k}", 100.0 * t / total);
                    }
                }
            }
            Ok(())
        }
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
                "{}: {} envs, {} threads, {} steps: pool {:.0} env-steps/s, raw mj_step bound {:.0} env-steps/s \
                 (restored every {} steps), ratio {:.3}",
                b.env_id,
                b.num_envs,
                b.threads,
                b.steps,
                b.pool_sps,
                b.raw_sps,
                b.mean_episode.map_or("-".to_string(), |m| m.to_string()),
                b.ratio()
            );
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let m = Cli::command().get_matches();
    let cli = match Cli::from_arg_matches(&m) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    match run(cli, &m) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
