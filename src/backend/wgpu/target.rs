//! The averaged target's combine, held back so that the critics' loss forms the target itself
//! (`shaders/reduce.wgsl` `half_mse_grad_pair` with `SETS`).
//!
//! On the fused path `averaged_value_target` / `averaged_twin_q_target` are two dispatches: the
//! K parameter sets' forward on s' (held back in `mlp.rs`, so it shares the dispatch of the
//! step's other forwards) and a per-row combine of the K values into y (`elementwise.wgsl`
//! `value_target_sets` / `twin_target_sets`). The op after it in a gradient step is the critics'
//! loss, one workgroup over the same rows, which reads y. So the combine waits too: when the next
//! op is `half_mse_grad_pair` against that y over those rows, that dispatch forms y row by row
//! itself and stores it (so y holds what the combine would have written); any other op, and
//! every submit, records the combine first ([`WgpuBackend::flush_held`]). y is the same bits
//! either way: both kernels form it with `targets.wgsl`, summing the sets in set order.
//! `ASAC_TARGET_JOIN=0` records the combine at once (for measuring the join).

use super::{Access, Raw, WgpuBackend, f, u32_of, words};

/// A combine recorded but not yet dispatched: y over `rows` rows from the values of `sets`
/// parameter sets (twin pairs for SAC-v2) the held-back forward writes into `part`.
pub(super) struct HeldTarget {
    pub twin: bool,
    pub rows: usize,
    pub sets: usize,
    pub gamma: f32,
    pub part: Raw,
    pub r: Raw,
    pub d: Raw,
    /// SAC-v2's entropy term: (log π(a'|s'), α).
    pub soft: Option<(Raw, Raw)>,
    pub y: Raw,
}

impl WgpuBackend {
    /// The combine of an averaged target whose K-set forward was just recorded: held back, or
    /// recorded at once when joining is off.
    pub(super) fn combine_target(&self, t: HeldTarget) {
        if !self.opts.fuse || self.tune.no_target_join {
            self.record_combine(&t);
            return;
        }
        assert!(self.held_target.borrow().is_none(), "a held-back combine is recorded before any other op");
        *self.held_target.borrow_mut() = Some(t);
    }

    /// Record `t` as its own dispatch.
    pub(super) fn record_combine(&self, t: &HeldTarget) {
        let mut bufs = vec![(1, Access::Read, &t.r), (2, Access::Read, &t.d), (3, Access::Read, &t.part)];
        if let Some((logp2, alpha)) = &t.soft {
            bufs.extend([(4, Access::Read, logp2), (5, Access::Read, alpha)]);
        }
        bufs.push((6, Access::ReadWrite, &t.y));
        let entry = if t.twin { "twin_target_sets" } else { "value_target_sets" };
        self.ew(entry, t.rows, u32_of(t.sets, "sets"), &[t.gamma, t.sets as f32], &bufs);
    }

    /// The critics' loss of [`super::Backend::half_mse_grad_pair`] joined with the held-back
    /// combine that produces its target, if there is one for `target` over `n` rows: `true`
    /// when it recorded that one dispatch, `false` (recording nothing) otherwise.
    pub(super) fn critic_loss_with_target(
        &self,
        n: usize,
        pred: [&Raw; 2],
        target: &Raw,
        grad: [&Raw; 2],
        metrics: &Raw,
        slots: [usize; 2],
    ) -> bool {
        let held = {
            let mut h = self.held_target.borrow_mut();
            if !h.as_ref().is_some_and(|t| t.y.id == target.id && t.rows == n) {
                return false;
            }
            h.take().unwrap()
        };
        let k = u32_of(held.sets, "sets");
        let w =
            [u32_of(n, "n"), u32_of(slots[0], "slot"), u32_of(slots[1], "slot"), k, f(held.gamma), f(k as f32), 0, 0];
        let mut bufs = vec![
            (1, Access::Read, pred[0]),
            (2, Access::Read, &held.part),
            (3, Access::Read, pred[1]),
            (4, Access::Read, &held.r),
            (9, Access::Read, &held.d),
            (5, Access::ReadWrite, grad[0]),
            (6, Access::ReadWrite, metrics),
            (7, Access::ReadWrite, grad[1]),
            (8, Access::ReadWrite, &held.y),
        ];
        if let Some((logp2, alpha)) = &held.soft {
            bufs.extend([(12, Access::Read, logp2), (13, Access::Read, alpha)]);
        }
        let spec = [("WG", self.opts.reduce_wg.into()), ("SETS", 1u32.into()), ("TWIN", u32::from(held.twin).into())];
        self.dispatch("reduce.wgsl", "half_mse_grad_pair", &spec, &words(&w), &bufs, (1, 1, 1));
        true
    }
}
