//! The averaged target's combine, held back so that the critics' loss forms the target itself
//! (`shaders/reduce.wgsl` `half_mse_grad_pair` with `SETS`).
//!
//! On the fused path `averaged_value_target` / `averaged_twin_q_target` are two dispatches: the
//! K parameter sets' forward on s' (held back in `mlp.rs`, so it shares the dispatch of the
//! step's other forwards) and a per-row combine of the K values into y (`reduce.wgsl`
//! `target_sets`). The op after it in a gradient step is the critics'
//! loss, one workgroup over the same rows, which reads y. So the combine waits too: when the next
//! op is `half_mse_grad_pair` against that y over those rows, that dispatch forms y row by row
//! itself and stores it (so y holds what the combine would have written); any other op, and
//! every submit, records the combine first ([`WgpuBackend::flush_held`]). y is the same bits
//! either way: both entry points form it with the same function (`critic_target`).
//! `ASAC_TARGET_JOIN=0` records the combine at once (for measuring the join).

use super::{Access, Raw, SpecValue, WgpuBackend, f, u32_of, words};

/// A combine recorded but not yet dispatched: y over `rows` rows from the values of `sets`
/// parameter sets (twin pairs for SAC-v2, which also has `soft`) the held-back forward writes
/// into `part`.
pub(super) struct HeldTarget {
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

impl HeldTarget {
    /// `reduce.wgsl`'s specialisation for this target (`SETS`, `TWIN`).
    pub fn spec(&self) -> [(&'static str, SpecValue); 2] {
        [("SETS", 1u32.into()), ("TWIN", u32::from(self.soft.is_some()).into())]
    }

    /// Words 3..8 of `reduce.wgsl`'s parameters: K, γ, K as a float.
    pub fn words(&self) -> [u32; 5] {
        let k = u32_of(self.sets, "sets");
        [k, f(self.gamma), f(k as f32), 0, 0]
    }

    /// The target's bindings in `reduce.wgsl`: the sets' values, r, d, y and SAC-v2's log π, α.
    pub fn bindings(&self) -> Vec<(u32, Access, &Raw)> {
        let mut b = vec![
            (2, Access::Read, &self.part),
            (4, Access::Read, &self.r),
            (9, Access::Read, &self.d),
            (8, Access::ReadWrite, &self.y),
        ];
        if let Some((logp2, alpha)) = &self.soft {
            b.extend([(12, Access::Read, logp2), (13, Access::Read, alpha)]);
        }
        b
    }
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

    /// Record `t` as its own dispatch (`reduce.wgsl` `target_sets`, one invocation per row).
    pub(super) fn record_combine(&self, t: &HeldTarget) {
        let mut w = vec![u32_of(t.rows, "rows"), 0, 0];
        w.extend(t.words());
        let mut spec = vec![("WG", 256u32.into())];
        spec.extend(t.spec());
        self.dispatch("reduce.wgsl", "target_sets", &spec, words(&w), &t.bindings(), self.grid(t.rows, 256));
    }

    /// The held-back combine if it writes `y` over `rows` rows (taken: the caller forms y).
    pub(super) fn take_target_for(&self, y: &Raw, rows: usize) -> Option<HeldTarget> {
        let mut h = self.held_target.borrow_mut();
        if h.as_ref().is_some_and(|t| t.y.id == y.id && t.rows == rows) { h.take() } else { None }
    }
}
