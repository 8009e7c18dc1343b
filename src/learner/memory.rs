//! What a learner and its replay buffer will allocate, checked against the backend's
//! [`Capacity`] before anything is allocated. A configuration the backend cannot hold is one
//! error naming the buffer, its size, what the backend allows and the setting to lower — not a
//! panic from the GPU backend halfway through building, nor an out-of-memory abort (or, on the
//! CPU, an out-of-memory kill hours into a run, when the replay buffer's pages fill).
//!
//! The list covers every buffer of [`super::Learner`] and [`super::Replay`] (the backend's own
//! scratch is small beside them). Sizes are computed with saturating arithmetic, so absurd
//! settings give the error, not an overflow.

use anyhow::{Result, bail};

use super::config::{LearnerConfig, Variant};
use super::nets::tape_floats;
use crate::backend::{Capacity, gb};

/// Buffers alike: `count` of `floats` each.
struct Need {
    what: String,
    setting: &'static str,
    floats: usize,
    count: usize,
}

impl Need {
    fn bytes(&self) -> u64 {
        (self.floats as u64).saturating_mul(4).saturating_mul(self.count as u64)
    }
}

fn needs(cfg: &LearnerConfig, obs: usize, act: usize) -> Vec<Need> {
    let v2 = cfg.variant == Variant::V2;
    let (n, cap, hid) = (cfg.batch_size, cfg.replay_capacity, cfg.hidden.as_slice());
    let [pi_l, q_l, v_l] = super::layouts(hid, obs, act);
    let (pi, q, v) = (pi_l.n_params(), q_l.n_params(), v_l.n_params());
    let need = |what: String, setting, floats, count| Need { what, setting, floats, count };
    let (set, sets) = if v2 { (q, 2) } else { (v, 1) };
    let (critic, actor) = (tape_floats(&q_l, n), tape_floats(&pi_l, n));
    let tapes = critic
        .saturating_mul(4) // Q₁, Q₂ at (s, a) and (s, ã)
        .saturating_add(actor.saturating_mul(if v2 { 2 } else { 1 })) // π(s), and π(s') for SAC-v2
        .saturating_add(if v2 { 0 } else { critic }); // V(s)
    // A tape is one buffer per layer output and per hidden gradient: the widest is rows × the
    // widest layer, and the inputs' widest is concat(s, a).
    let layer = n.saturating_mul(pi_l.max_width());
    let inputs = n.saturating_mul(q_l.in_dim());
    vec![
        need(
            format!("the replay buffer's observations and next observations ({cap} × {obs} floats each)"),
            "--replay-capacity",
            cap.saturating_mul(obs),
            2,
        ),
        need(
            format!("the replay buffer's actions ({cap} × {act} floats)"),
            "--replay-capacity",
            cap.saturating_mul(act),
            1,
        ),
        need(format!("the replay buffer's rewards and ends ({cap} floats)"), "--replay-capacity", cap, 2),
        need(format!("π's parameters, gradients and Adam moments ({pi} floats)"), "--hidden", pi, 4),
        need(format!("Q₁'s and Q₂'s parameters, gradients and Adam moments ({q} floats)"), "--hidden", q, 8),
        need(format!("the target network ({set} floats)"), "--hidden", set, sets),
        need(format!("V's parameters, gradients and Adam moments ({v} floats)"), "--hidden", v, if v2 { 0 } else { 4 }),
        need(
            format!("the snapshot ring ({} sets × {set} floats)", cfg.k - 1),
            "--k (or --hidden)",
            (cfg.k - 1).saturating_mul(set),
            sets,
        ),
        need(
            format!("the minibatch's activations ({n} rows)"),
            "--batch-size (or --hidden)",
            layer,
            tapes.div_ceil(layer.max(1)),
        ),
        need(format!("the minibatch's inputs ({n} rows)"), "--batch-size", inputs, 8),
    ]
}

/// Whether a learner of `cfg` for `obs`/`act` dimensions, with its replay buffer, fits `cap`:
/// the first buffer larger than the backend's largest, else the whole sum against the memory
/// the backend can use (where it knows it), as one error naming what to lower.
pub(crate) fn check_fits(cfg: &LearnerConfig, obs: usize, act: usize, cap: &Capacity) -> Result<()> {
    let needs = needs(cfg, obs, act);
    let (max_floats, limit) = &cap.max_buffer;
    if let Some(big) = needs.iter().find(|x| x.count > 0 && x.floats > *max_floats) {
        bail!(
            "{} would take one buffer of {}, more than this backend's largest, {} ({limit}): lower {}",
            big.what,
            gb((big.floats as u64).saturating_mul(4)),
            gb((*max_floats as u64).saturating_mul(4)),
            big.setting
        );
    }
    if let Some((have, what)) = &cap.total_bytes {
        let total = needs.iter().fold(0u64, |a, x| a.saturating_add(x.bytes()));
        if total > *have {
            let top = needs.iter().max_by_key(|x| x.bytes()).expect("the list is not empty");
            bail!(
                "this configuration needs about {} of memory ({} alone {}), more than the {} {what}: lower {}",
                gb(total),
                top.what,
                gb(top.bytes()),
                gb(*have),
                top.setting
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cap(max_floats: usize, total: Option<u64>) -> Capacity {
        Capacity {
            max_buffer: (max_floats, "test limit".into()),
            total_bytes: total.map(|t| (t, "test memory".into())),
        }
    }

    #[test]
    fn the_defaults_fit_a_small_device() {
        // Humanoid's dimensions (348, 17) with a million-transition replay buffer: 1.39 GB of
        // observations, under the 2 GiB binding limit many GPUs have.
        check_fits(&LearnerConfig::default(), 348, 17, &cap((1 << 31) / 4, None)).unwrap();
    }

    #[test]
    fn a_replay_buffer_too_large_for_one_buffer_names_its_setting() {
        let cfg = LearnerConfig { replay_capacity: 10_000_000, ..Default::default() };
        let e = check_fits(&cfg, 348, 17, &cap((1 << 31) / 4, None)).unwrap_err().to_string();
        assert!(e.contains("replay buffer's observations") && e.contains("13.92 GB"), "{e}");
        assert!(e.contains("test limit") && e.ends_with("lower --replay-capacity"), "{e}");
    }

    #[test]
    fn wide_networks_name_the_hidden_widths() {
        let cfg = LearnerConfig { hidden: vec![100_000, 100_000], ..Default::default() };
        let e = check_fits(&cfg, 11, 3, &cap((1 << 31) / 4, None)).unwrap_err().to_string();
        assert!(e.contains("parameters") && e.ends_with("lower --hidden"), "{e}");
    }

    #[test]
    fn a_run_larger_than_memory_names_its_largest_part() {
        let cfg = LearnerConfig { replay_capacity: 5_000_000, ..Default::default() };
        let e = check_fits(&cfg, 348, 17, &cap(usize::MAX, Some(8_000_000_000))).unwrap_err().to_string();
        assert!(e.contains("needs about 14.") && e.contains("more than the 8.00 GB test memory"), "{e}");
        assert!(e.ends_with("lower --replay-capacity"), "{e}");
        // The same run fits where there is the memory for it.
        check_fits(&cfg, 348, 17, &cap(usize::MAX, Some(16_000_000_000))).unwrap();
    }

    #[test]
    fn absurd_sizes_saturate_instead_of_overflowing() {
        let cfg = LearnerConfig { hidden: vec![usize::MAX / 2, usize::MAX / 2], ..Default::default() };
        assert!(check_fits(&cfg, 11, 3, &cap(usize::MAX - 1, None)).is_err());
    }

    #[test]
    fn counts_match_the_learners_allocations() {
        // π, Q₁, Q₂ and V of Hopper's dimensions: the flat layout's parameter counts.
        let [pi, q, _] = super::super::layouts(&[256, 256], 11, 3);
        assert_eq!(pi.n_params(), 12 * 256 + 257 * 256 + 257 * 6);
        assert_eq!(q.n_params(), 15 * 256 + 257 * 256 + 257);
        assert_eq!(pi.n_params(), pi.layers().map(|l| l.n_params()).sum::<usize>());
    }
}
