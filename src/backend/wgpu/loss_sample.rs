//! The critics' loss held back so that the step's policy sample can share its dispatch
//! (`shaders/reduce.wgsl` `half_mse_grad_pair_sample`).
//!
//! In a gradient step the critics' loss (`half_mse_grad_pair`, one workgroup) is followed by
//! ã ~ π(·|s) (`sample_policy_into`, one invocation per row): both read only what the step's
//! first forwards wrote and neither reads what the other writes, yet as two dispatches they are
//! two links of the step's dependent chain. So on the fused path the loss waits: when the next op
//! is a sample independent of it, one dispatch runs the loss in workgroup 0 and the sample in
//! workgroups 1..; any other op, and every submit, records the loss alone first
//! ([`WgpuBackend::flush_held`]). The values are the same bits either way: the joined entry runs
//! the loss's own body and the sample's arithmetic from `tanh_gaussian.wgsl`, which
//! `policy.wgsl`'s `sample_into` runs too. `ASAC_LOSS_SAMPLE=0` records the loss at once (for
//! measuring the join).

use super::{Access, NoiseAt, Raw, SpecValue, WgpuBackend, u32_of, words};

/// A critics' loss recorded but not yet dispatched: `reduce.wgsl` `half_mse_grad_pair` with these
/// specialisations, parameter words (8) and bindings.
pub(super) struct HeldLoss {
    pub spec: Vec<(&'static str, SpecValue)>,
    pub words: Vec<u32>,
    pub bufs: Vec<(u32, Access, Raw)>,
}

/// A policy sample (`sample_policy_into`'s arguments) that may join a held-back loss.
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

impl HeldLoss {
    fn refs(&self) -> Vec<(u32, Access, &Raw)> {
        self.bufs.iter().map(|(b, a, r)| (*b, *a, r)).collect()
    }

    /// Whether `s` neither writes a buffer the loss binds nor reads one the loss writes.
    fn independent_of(&self, s: &Sample) -> bool {
        let writes_shared = s.outs.iter().any(|o| self.bufs.iter().any(|(_, _, r)| r.id == o.id));
        let reads_written = self.bufs.iter().any(|(_, a, r)| *a == Access::ReadWrite && r.id == s.head.id);
        !writes_shared && !reads_written
    }
}

impl WgpuBackend {
    /// The critics' loss `l`: held back for the next op, or recorded at once when joining is off.
    pub(super) fn hold_loss(&self, l: HeldLoss) {
        if self.tune.no_loss_sample {
            self.record_loss(&l);
            return;
        }
        self.flush_held(); // what was recorded before the loss runs before it
        *self.held_loss.borrow_mut() = Some(l);
    }

    /// Record `l` as its own dispatch.
    pub(super) fn record_loss(&self, l: &HeldLoss) {
        self.dispatch("reduce.wgsl", "half_mse_grad_pair", &l.spec, words(&l.words), &l.refs(), (1, 1, 1));
    }

    /// Record `s` beside the held-back loss in one dispatch, if a loss is held and `s` is
    /// independent of it; `false` (nothing recorded, the loss still held) otherwise.
    pub(super) fn sample_beside_loss(&self, s: &Sample) -> bool {
        let wg = self.opts.reduce_wg;
        let groups = 1 + s.rows.div_ceil(wg as usize);
        let fits = groups <= self.ctx.limits.max_compute_workgroups_per_dimension as usize;
        let l = {
            let mut held = self.held_loss.borrow_mut();
            match held.take() {
                Some(l) if fits && l.independent_of(s) => l,
                other => {
                    *held = other;
                    return false;
                }
            }
        };
        let mut w = l.words.clone();
        assert_eq!(w.len(), 8, "the loss's parameters are RedParams' first 8 words");
        w.extend([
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
        ]);
        let mut spec = l.spec.clone();
        spec.push(("SAMPLE", 1u32.into()));
        let mut bufs = l.refs();
        bufs.push((14, Access::Read, s.head));
        bufs.extend((15..).zip(s.outs).map(|(b, r)| (b, Access::ReadWrite, r)));
        let groups = u32_of(groups, "workgroups");
        self.dispatch("reduce.wgsl", "half_mse_grad_pair_sample", &spec, words(&w), &bufs, (groups, 1, 1));
        true
    }
}
