//! Single dispatches held back so that the next op of a gradient step can join them: two
//! dependent links of the step's chain become one dispatch.
//!
//! | held dispatch | the op that may join it | joined as |
//! |---|---|---|
//! | the critics' loss (`reduce.wgsl` `half_mse_grad_pair`) | the policy sample ã ~ π(·\|s) (`sample_policy_into`), independent of it | `half_mse_grad_pair_sample`: the loss in workgroup 0, the sample in workgroups 1.. |
//! | the critics' input-layer backward beside the summed action gradient g_a (`dense.wgsl` `DUAL` + `BESIDE` + `SUM`) | the tanh-Gaussian backward of exactly that g_a (`tanh_gaussian_backward`) | the same dispatch with `TGB`: each g_a element's store also stores its two d_head elements |
//!
//! Any other op, and every submit, records the held dispatch alone first
//! ([`WgpuBackend::flush_held`]). The values are the same bits either way: a joined dispatch runs
//! the held kernel's own code and the joining op's arithmetic from `tanh_gaussian.wgsl`, which
//! `policy.wgsl`'s kernels run too. `ASAC_LOSS_SAMPLE=0` / `ASAC_TANH_JOIN=0` record the held
//! kind at once (for measuring each join on a card).

use super::{Access, NoiseAt, Raw, SpecValue, WgpuBackend, u32_of, words};

/// A dispatch recorded but not yet issued.
pub(super) struct HeldDispatch {
    pub shader: &'static str,
    pub entry: &'static str,
    pub spec: Vec<(&'static str, SpecValue)>,
    pub params: Vec<u8>,
    pub bufs: Vec<(u32, Access, Raw)>,
    pub groups: (u32, u32, u32),
    pub join: Join,
}

/// What may join a held dispatch.
pub(super) enum Join {
    /// The critics' loss (its parameters are `RedParams`' first 8 words): a policy sample.
    Sample,
    /// The input-layer backward whose summed action gradient goes to buffer `out` (`rows` × `cols`,
    /// row-major from element 0): the tanh-Gaussian backward of that gradient.
    TanhBackward { out: u64, rows: usize, cols: usize },
}

/// A policy sample (`sample_policy_into`'s arguments).
pub(super) struct Sample<'a> {
    pub rows: usize,
    pub act_dim: usize,
    pub head: &'a Raw,
    pub noise: NoiseAt,
    /// ε, a, log π and concat(s, a), written.
    pub outs: [&'a Raw; 4],
    pub sa_stride: usize,
    pub sa_off: usize,
}

/// A tanh-Gaussian backward (`tanh_gaussian_backward`'s arguments).
pub(super) struct TanhBackward<'a> {
    pub rows: usize,
    pub act_dim: usize,
    /// head, ε, a, g_a, g_logp, read.
    pub ins: [&'a Raw; 5],
    pub d_head: &'a Raw,
}

impl HeldDispatch {
    fn refs(&self) -> Vec<(u32, Access, &Raw)> {
        self.bufs.iter().map(|(b, a, r)| (*b, *a, r)).collect()
    }

    /// Whether an op reading `reads` and writing `writes` neither writes a buffer this dispatch
    /// binds nor reads one it writes, apart from the buffers in `shared` (read in the joined
    /// dispatch from what this one computes in the same invocation, not from memory).
    fn independent_of(&self, reads: &[&Raw], writes: &[&Raw], shared: &[u64]) -> bool {
        let bound = |r: &Raw| self.bufs.iter().any(|(_, _, b)| b.id == r.id);
        let written = |r: &Raw| self.bufs.iter().any(|(_, a, b)| *a == Access::ReadWrite && b.id == r.id);
        !writes.iter().any(|w| bound(w)) && !reads.iter().any(|r| written(r) && !shared.contains(&r.id))
    }
}

impl WgpuBackend {
    /// `h`: held back for the next op, or recorded at once when its join is off.
    pub(super) fn hold(&self, h: HeldDispatch) {
        let off = match h.join {
            Join::Sample => self.tune.no_loss_sample,
            Join::TanhBackward { .. } => self.tune.no_tanh_join,
        };
        if off {
            self.record_held(&h);
            return;
        }
        self.flush_held(); // what was recorded before `h` runs before it
        *self.held_op.borrow_mut() = Some(h);
    }

    /// Record `h` as its own dispatch.
    pub(super) fn record_held(&self, h: &HeldDispatch) {
        self.dispatch(h.shader, h.entry, &h.spec, &h.params, &h.refs(), h.groups);
    }

    /// The held dispatch if `fits` it (taken), else `None` (it stays held).
    fn take_held(&self, fits: impl FnOnce(&HeldDispatch) -> bool) -> Option<HeldDispatch> {
        let mut held = self.held_op.borrow_mut();
        if held.as_ref().is_some_and(fits) { held.take() } else { None }
    }

    /// Record `s` beside the held-back critics' loss in one dispatch, if that loss is held and
    /// `s` is independent of it; `false` (nothing recorded) otherwise.
    pub(super) fn sample_beside_loss(&self, s: &Sample) -> bool {
        let wg = self.opts.reduce_wg;
        let groups = 1 + s.rows.div_ceil(wg as usize);
        let fits = groups <= self.ctx.limits.max_compute_workgroups_per_dimension as usize;
        let Some(l) =
            self.take_held(|h| fits && matches!(h.join, Join::Sample) && h.independent_of(&[s.head], &s.outs, &[]))
        else {
            return false;
        };
        assert_eq!(l.params.len(), 32, "the loss's parameters are RedParams' first 8 words");
        let mut params = l.params.clone();
        params.extend_from_slice(words(&[
            u32_of(s.rows, "rows"),
            u32_of(s.act_dim, "act_dim"),
            u32_of(s.sa_stride, "stride"),
            u32_of(s.sa_off, "offset"),
            s.noise.seed as u32,
            (s.noise.seed >> 32) as u32,
            s.noise.stream as u32,
            (s.noise.stream >> 32) as u32,
            s.noise.step,
            s.noise.elem_offset,
        ]));
        let mut spec = l.spec.clone();
        spec.push(("SAMPLE", 1u32.into()));
        let mut bufs = l.refs();
        bufs.push((14, Access::Read, s.head));
        bufs.extend((15..).zip(s.outs).map(|(b, r)| (b, Access::ReadWrite, r)));
        let groups = (u32_of(groups, "workgroups"), 1, 1);
        self.dispatch("reduce.wgsl", "half_mse_grad_pair_sample", &spec, &params, &bufs, groups);
        true
    }

    /// Record `t` in the epilogue of the held-back input-layer backward whose summed action
    /// gradient `t` reads, if that is held, has `t`'s shape and `t` is otherwise independent of
    /// it; `false` (nothing recorded) otherwise.
    pub(super) fn tanh_backward_in_sum(&self, t: &TanhBackward) -> bool {
        let g_a = t.ins[3].id;
        let bindings = self.ctx.limits.max_storage_buffers_per_shader_stage >= 23;
        let Some(h) = self.take_held(|h| {
            bindings
                && matches!(h.join, Join::TanhBackward { out, rows, cols }
                    if out == g_a && rows == t.rows && cols == t.act_dim)
                && h.independent_of(&t.ins, &[t.d_head], &[g_a])
        }) else {
            return false;
        };
        let mut spec = h.spec.clone();
        spec.push(("TGB", 1u32.into()));
        let mut bufs = h.refs();
        let [head, eps, a, _, g_logp] = t.ins;
        bufs.extend([
            (19, Access::Read, head),
            (20, Access::Read, eps),
            (21, Access::Read, a),
            (22, Access::Read, g_logp),
            (23, Access::ReadWrite, t.d_head),
        ]);
        self.dispatch(h.shader, h.entry, &spec, &h.params, &bufs, h.groups);
        true
    }
}
