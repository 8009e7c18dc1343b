//! [`LearnerConfig`]: every hyperparameter of the learner, each documented, each default set in
//! exactly one place ([`LearnerConfig::default`], the paper's values). Missing fields of a
//! deserialised config take those defaults; unknown fields are an error.

use anyhow::{Result, ensure};
use serde::{Deserialize, Serialize};

/// Which SAC.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// SAC of Haarnoja et al. 2018 as used by the Averaged-SAC paper: value network V_ψ with a
    /// Polyak target ψ̄, twin soft-Q networks, the K averaged estimates taken over value targets:
    /// `y = r + γ(1−d)·(1/K)·Σₖ V_ψ̄ₖ(s')`.
    V1,
    /// SAC of Haarnoja et al. 2019 ("SAC-v2"): no V network, twin target Q networks,
    /// `y = r + γ(1−d)·[(1/K)·Σₖ minᵢ Q̄ₖ,ᵢ(s', a') − α·log π(a'|s')]`, a' ~ π(·|s'). The
    /// published SAC-v2 also learns α: combine with `alpha_mode = auto`
    /// ([`LearnerConfig::sac_v2`]).
    V2,
}

/// What a snapshot of the ring copies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SnapshotSource {
    /// The target network(s) ψ̄ (or Q̄₁, Q̄₂) right after that step's Polyak update.
    Target,
    /// The online network(s) ψ (or Q₁, Q₂) right after that step's Adam update.
    Online,
}

/// How the entropy temperature α is set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlphaMode {
    /// α = `alpha` throughout.
    Fixed,
    /// α learned by Adam on log α with `J(α) = mean(−α(log π(ã|s) + H̄))`, starting at `alpha`.
    Auto,
}

/// The learner's hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// SAC-v1 (V network; the paper) or SAC-v2 (twin target Q).
    pub variant: Variant,
    /// K, the number of target parameter sets averaged in the bootstrap target: the current
    /// target plus the K−1 most recent snapshots. K = 1 is exactly standard SAC.
    pub k: usize,
    /// A snapshot of the target (or online) network is pushed into the ring every this many
    /// gradient steps (after steps M, 2M, …). The paper's epoch.
    pub snapshot_interval: u64,
    /// Whether snapshots copy the target or the online network.
    pub snapshot_source: SnapshotSource,
    /// Discount γ.
    pub gamma: f64,
    /// Polyak coefficient τ of `ψ̄ ← τψ + (1 − τ)ψ̄`.
    pub tau: f64,
    /// Adam learning rate of every network and of log α.
    pub lr: f64,
    /// Adam β₁.
    pub adam_beta1: f64,
    /// Adam β₂.
    pub adam_beta2: f64,
    /// Adam ε.
    pub adam_eps: f64,
    /// Minibatch size (transitions per gradient step, sampled uniformly with replacement).
    pub batch_size: usize,
    /// Hidden layer widths of every network (ReLU).
    pub hidden: Vec<usize>,
    /// Capacity of the replay ring, in transitions.
    pub replay_capacity: usize,
    /// The fixed temperature α, or the initial α when `alpha_mode = auto`.
    pub alpha: f64,
    /// Fixed or learned α.
    pub alpha_mode: AlphaMode,
    /// The entropy target H̄ of the learned α; `None` means −dim(A).
    pub target_entropy: Option<f64>,
}

impl Default for LearnerConfig {
    /// The paper's defaults (Ding et al. 2021, Haarnoja et al. 2018).
    fn default() -> Self {
        Self {
            variant: Variant::V1,
            k: 10,
            snapshot_interval: 1000,
            snapshot_source: SnapshotSource::Target,
            gamma: 0.99,
            tau: 5e-3,
            lr: 3e-4,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            batch_size: 256,
            hidden: vec![256, 256],
            replay_capacity: 1_000_000,
            alpha: 0.2,
            alpha_mode: AlphaMode::Fixed,
            target_entropy: None,
        }
    }
}

impl LearnerConfig {
    /// The published SAC-v2 setting: twin target Q, learned α (starting at the default α).
    pub fn sac_v2() -> Self {
        Self { variant: Variant::V2, alpha_mode: AlphaMode::Auto, ..Self::default() }
    }

    /// Reject settings the learner cannot run.
    pub fn validate(&self) -> Result<()> {
        ensure!(self.k >= 1, "k must be at least 1 (k = 1 is plain SAC), got {}", self.k);
        ensure!(self.snapshot_interval >= 1, "snapshot_interval must be at least 1");
        ensure!(self.batch_size >= 1, "batch_size must be at least 1");
        ensure!(self.replay_capacity >= 1, "replay_capacity must be at least 1");
        ensure!(self.replay_capacity <= u32::MAX as usize, "replay_capacity must fit in u32");
        ensure!(self.hidden.iter().all(|&h| h > 0), "hidden widths must be positive");
        ensure!((0.0..=1.0).contains(&self.gamma), "gamma must be in [0, 1]");
        ensure!(self.tau > 0.0 && self.tau <= 1.0, "tau must be in (0, 1]");
        ensure!(self.lr > 0.0, "lr must be positive");
        ensure!((0.0..1.0).contains(&self.adam_beta1) && (0.0..1.0).contains(&self.adam_beta2), "Adam betas in [0, 1)");
        ensure!(self.adam_eps > 0.0, "adam_eps must be positive");
        ensure!(self.alpha > 0.0, "alpha must be positive");
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers() {
        let c = LearnerConfig::default();
        assert_eq!((c.gamma, c.tau, c.lr, c.batch_size, c.k, c.snapshot_interval), (0.99, 5e-3, 3e-4, 256, 10, 1000));
        assert_eq!((c.alpha, c.alpha_mode, c.variant), (0.2, AlphaMode::Fixed, Variant::V1));
        assert_eq!((c.hidden.clone(), c.replay_capacity), (vec![256, 256], 1_000_000));
        assert_eq!((c.adam_beta1, c.adam_beta2, c.adam_eps), (0.9, 0.999, 1e-8));
        c.validate().unwrap();
        assert_eq!(LearnerConfig::sac_v2().alpha_mode, AlphaMode::Auto);
    }

    #[test]
    fn serde_round_trip_defaults_and_unknown_fields() {
        let c =
            LearnerConfig { k: 5, variant: Variant::V2, snapshot_source: SnapshotSource::Online, ..Default::default() };
        let s = serde_json::to_string(&c).unwrap();
        assert!(s.contains("\"variant\":\"v2\"") && s.contains("\"snapshot_source\":\"online\""), "{s}");
        assert_eq!(serde_json::from_str::<LearnerConfig>(&s).unwrap(), c);
        let partial: LearnerConfig = serde_json::from_str(r#"{"k": 1, "alpha_mode": "auto"}"#).unwrap();
        assert_eq!(partial, LearnerConfig { k: 1, alpha_mode: AlphaMode::Auto, ..Default::default() });
        assert!(serde_json::from_str::<LearnerConfig>(r#"{"kk": 1}"#).is_err());
        assert!(LearnerConfig { k: 0, ..Default::default() }.validate().is_err());
    }
}
