//! [`TrainConfig`]: every setting of a training run besides the learner's hyperparameters
//! ([`LearnerConfig`]), each documented, each default in exactly one place
//! ([`TrainConfig::default`]). The CLI's defaults are read from here; the resolved config is
//! printed and saved (`config.json`) at the start of every run.

use std::path::PathBuf;

use anyhow::{Result, ensure};
use serde::{Deserialize, Serialize};

use crate::learner::LearnerConfig;

/// When gradient steps happen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// The paper's: collect a full episode per env, then as many gradient steps as
    /// transitions were collected (with N envs: once N episodes have ended since the last round).
    Paper,
    /// After warm-up, `updates_per_step` gradient steps per env transition (N·U per vector step).
    Step,
}

/// Which backend runs the network math.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum BackendChoice {
    /// Plain Rust (the reference; runs everywhere).
    Cpu,
    /// WGSL compute shaders through wgpu.
    Wgpu,
    /// wgpu when a hardware adapter exists, else the CPU backend.
    Auto,
}

/// A training run's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Gymnasium id of the task.
    pub env: String,
    /// Envs stepped in lockstep (each vector step adds this many transitions).
    pub num_envs: usize,
    /// Env-pool worker threads; `None` = the machine's cores (results do not depend on it).
    pub threads: Option<usize>,
    /// Env transitions to collect in total.
    pub total_steps: u64,
    /// Seed of every random draw (env resets, warm-up actions, init, minibatches, noise).
    pub seed: u64,
    /// Backend of the learner.
    pub backend: BackendChoice,
    /// When gradient steps happen.
    pub schedule: Schedule,
    /// U: gradient steps per env transition (`schedule = step`).
    pub updates_per_step: usize,
    /// Transitions collected with uniform random actions before learning starts.
    pub warmup_steps: u64,
    /// Evaluate every this many env steps (0 = only at the end).
    pub eval_every: u64,
    /// Deterministic-policy episodes per evaluation (run in parallel, one env each).
    pub eval_episodes: usize,
    /// Log the learner's losses every this many env steps.
    pub log_every: u64,
    /// Write a checkpoint every this many env steps (0 = only at the end).
    pub checkpoint_every: u64,
    /// Stop early once an evaluation's mean return reaches this (None: run to `total_steps`).
    pub stop_at_return: Option<f64>,
    /// The run directory (config, logs, checkpoint).
    pub out: PathBuf,
    /// The learner's hyperparameters.
    pub learner: LearnerConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            env: "Hopper-v5".into(),
            num_envs: 1,
            threads: None,
            total_steps: 1_000_000,
            seed: 0,
            backend: BackendChoice::Auto,
            schedule: Schedule::Step,
            updates_per_step: 1,
            warmup_steps: 10_000,
            eval_every: 10_000,
            eval_episodes: 10,
            log_every: 1_000,
            checkpoint_every: 100_000,
            stop_at_return: None,
            out: PathBuf::from("runs/default"),
            learner: LearnerConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Reject settings that cannot run, with one line naming the setting.
    pub fn validate(&self) -> Result<()> {
        crate::envs::task(&self.env)?;
        ensure!(self.num_envs >= 1, "--num-envs must be at least 1");
        ensure!(self.threads != Some(0), "--threads must be at least 1");
        ensure!(self.total_steps >= 1, "--total-steps must be at least 1");
        ensure!(self.updates_per_step >= 1, "--updates-per-step must be at least 1");
        ensure!(self.eval_episodes >= 1, "--eval-episodes must be at least 1");
        ensure!(self.log_every >= 1, "--log-every must be at least 1");
        self.learner.validate()
    }
}
