//! The metric names the trainer logs (TensorBoard tags; the `name` column of the logs).

/// Undiscounted return of each finished training episode, at the env step it finished.
pub const EPISODIC_RETURN: &str = "charts/episodic_return";
/// Length (env steps) of each finished training episode.
pub const EPISODIC_LENGTH: &str = "charts/episodic_length";
/// Mean return over the evaluation episodes.
pub const EVAL_RETURN_MEAN: &str = "eval/return_mean";
/// Standard deviation of the return over the evaluation episodes.
pub const EVAL_RETURN_STD: &str = "eval/return_std";
/// Soft-Q loss J_Q (mean of the twin critics).
pub const LOSS_Q: &str = "losses/q";
/// Value loss J_V.
pub const LOSS_V: &str = "losses/v";
/// Policy loss J_π.
pub const LOSS_PI: &str = "losses/pi";
/// Temperature loss J(α).
pub const LOSS_ALPHA: &str = "losses/alpha";
/// Current temperature α.
pub const ALPHA: &str = "stats/alpha";
/// Mean of Q over the minibatch.
pub const Q_MEAN: &str = "stats/q_mean";
/// Mean of the (averaged) bootstrap target y over the minibatch.
pub const TARGET_MEAN: &str = "stats/target_mean";
/// Environment steps per second (wall clock: kept out of the deterministic logs).
pub const ENV_SPS: &str = "perf/env_sps";
/// Gradient steps per second (wall clock: kept out of the deterministic logs).
pub const GRAD_SPS: &str = "perf/grad_sps";

/// Every name above, in a fixed order.
pub const ALL: &[&str] = &[
    EPISODIC_RETURN,
    EPISODIC_LENGTH,
    EVAL_RETURN_MEAN,
    EVAL_RETURN_STD,
    LOSS_Q,
    LOSS_V,
    LOSS_PI,
    LOSS_ALPHA,
    ALPHA,
    Q_MEAN,
    TARGET_MEAN,
    ENV_SPS,
    GRAD_SPS,
];

/// Name prefixes of wall-clock-dependent metrics. Metrics under these go to `perf.csv` (and
/// TensorBoard) instead of `scalars.csv` / `scalars.jsonl`, so that those two files of two
/// runs with the same seed compare bitwise.
pub const WALL_CLOCK_PREFIXES: &[&str] = &["perf/"];

/// Whether `name` is a wall-clock metric (see [`WALL_CLOCK_PREFIXES`]).
pub fn is_wall_clock(name: &str) -> bool {
    WALL_CLOCK_PREFIXES.iter().any(|p| name.starts_with(p))
}
