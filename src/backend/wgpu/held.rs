//! Single dispatches held back so that the next op of a gradient step can join them: two
//! dependent links of the step's chain become one dispatch.
//!
//! | held dispatch | the op that may join it | joined as |
//! |---|---|---|
//! | the critics' loss (`reduce.wgsl` `half_mse_grad_pair`) | SAC's soft losses (`value_and_policy_loss_grad`, `policy_loss_grad`), independent of it but for other slots of the same metrics | `soft_losses_grad` with `CRITIC`: the critics' loss in workgroup 0, the soft losses in workgroup 1 |
//! | a policy sample (`policy.wgsl` `sample_into`) that joined nothing | a second policy sample, independent of it (SAC-v2's ã ~ π(·\|s) after a' ~ π(·\|s')) | `sample_into` with `TWO`: the second sample in the workgroups after the first's |
//! | SAC's soft losses (`reduce.wgsl` `soft_losses_grad`, beside the critics' loss or not) | the temperature's loss on the same log π and α, into the same metrics (`alpha_loss_grad`) | `soft_losses_grad` with `ALPHA`: the temperature's loss in the workgroup after the soft losses' |
//! | Adam on the networks (`adam.wgsl` `adam_many`, the step's last dispatch) | exp of a member's new parameters (`exp`: the learned α = exp(log α)) | `adam_many` with `EXP`: the updating invocation also stores the exp |
//! | the critics' rank-one heads' backward beside Q(s, ã)'s (`dense.wgsl` `PAIR` + `DUAL` + `BESIDE`, out = 1) | the backward of the hidden layer below, through exactly the data gradients it writes (`linear_backward_pair_beside`) | the hidden layer's dispatch with `HEAD`: the head's data gradient formed where the hidden jobs load it (and stored once), its weight gradient as a fourth job |
//! | Adam on the networks (with the exp or not) | the next step's minibatch (`sample_and_gather`), independent of it: it reads the replay and writes the batch buffers, which no later op of the step reads | `adam_many` with `GATHER`: the minibatch (`minibatch.wgsl`) in the workgroups after Adam's |
//! | the critics' input-layer backward beside the summed action gradient g_a (`dense.wgsl` `DUAL` + `BESIDE` + `SUM`) | the tanh-Gaussian backward of exactly that g_a (`tanh_gaussian_backward`) | the same dispatch with `TGB`: each g_a element's store also stores its two d_head elements |
//!
//! Any other op, and every submit, records the held dispatch alone first
//! ([`WgpuBackend::flush_held`]). The values are the same bits either way: a joined dispatch runs
//! the held kernel's own code and the joining op's arithmetic from the same function or library
//! (`tanh_gaussian.wgsl`, `minibatch.wgsl`) as the standalone kernel. `ASAC_LOSS_SOFT=0` /
//! `ASAC_SAMPLE_PAIR=0` / `ASAC_ALPHA_JOIN=0` / `ASAC_TANH_JOIN=0` / `ASAC_EXP_JOIN=0` /
//! `ASAC_GATHER_JOIN=0` keep that join from happening (for measuring each join on a card). The
//! head's join is off by default (`WgpuOptions::head_join`, `ASAC_HEAD_JOIN=1`): on an H200 it
//! was ≈ 1.7 % slower at batch 256 (benches/NOTES.md, session 21). It is the one join that
//! crosses a dependency: the joining dispatch forms what it reads from the held one's inputs
//! with the held one's arithmetic (`dense.wgsl` `hd_a`), so each value is still computed as the
//! held dispatch computes it.
//!
//! The minibatch joins across a step boundary: `Learner::update` records step t's Adam, then step
//! t + 1's minibatch, so every step of an update but the first has no dispatch for its minibatch.

use super::{Access, DenseKernel, Gemm, Layer, NoiseAt, Raw, SpecValue, WgpuBackend, u32_of, words};

/// Storage bindings of a hidden layer's `BESIDE` backward with the head above it (`dense.wgsl`
/// `HEAD`: 18 + 8).
const HEAD_BINDINGS: u32 = 26;

/// Storage bindings of the critics' loss beside the soft losses and the temperature's loss at
/// most (`reduce.wgsl`: 11 + 11 + 1); a device with fewer per stage runs them apart.
const LOSSES_BINDINGS: u32 = 23;
/// Byte offset of the soft losses' parameter words in `reduce.wgsl`'s `RedParams` (after the
/// critics' loss's 8 words, which a soft-losses dispatch alone leaves zero).
const SOFT_PARAMS: usize = 4 * 8;

/// `policy.wgsl`'s workgroup size for the samples.
pub(super) const SAMPLE_WG: u32 = 64;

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
    /// The critics' loss (its parameters are `RedParams`' first 8 words), into `metrics` at
    /// `slots`: the soft losses.
    SoftLosses { metrics: u64, slots: [usize; 2] },
    /// A policy sample of `rows` rows (its parameters are `PolicyParams`' 12 words, its grid
    /// one-dimensional): a second sample.
    SecondSample { rows: usize },
    /// The soft losses (beside the critics' loss or not) over `n` rows of the buffers `logp` and
    /// `alpha`, into `metrics` at the slots `used` (their parameter words 8 + 3 and 8 + 4
    /// unused): the temperature's loss of the same three.
    Alpha { n: usize, logp: u64, alpha: u64, metrics: u64, used: Vec<usize> },
    /// Adam on members whose parameter buffers are these (`p`'s id, elements), member j's
    /// `members[j].w` at parameter word 8 + 4j + 3, over `workgroups` workgroups, member j with a
    /// Polyak target where `polyak[j]`: exp of a member's new parameters (while `exp`: once one has
    /// joined, no other), and the next step's minibatch.
    Adam { members: Vec<(u64, usize)>, exp: bool, workgroups: u32, polyak: [bool; 4] },
    /// The input-layer backward whose summed action gradient goes to buffer `out` (`rows` × `cols`,
    /// row-major from element 0): the tanh-Gaussian backward of that gradient.
    TanhBackward { out: u64, rows: usize, cols: usize },
    /// The twin critics' backward through their rank-one heads beside a second batch's: the
    /// backward of the hidden layer below through exactly its data gradients.
    Head(Box<HeadBackward>),
}

/// A held-back rank-one head's `PAIR` + `DUAL` + `BESIDE` backward (`WgpuBackend::backward_dual`'s
/// arguments and jobs), per member: output gradient, input (h, also the ReLU mask), data
/// gradient written, for the batch with the weight gradients and (`b…`) the one beside.
pub(super) struct HeadBackward {
    pub rows: usize,
    pub layer: Layer,
    /// The weight-gradient and data-gradient jobs (load orders as flags).
    pub jobs: (Gemm, Gemm),
    /// Whether its dispatch runs tiled over a padded k (its data gradient's k = 1 < BK).
    pub pad: bool,
    pub params: [u64; 2],
    pub grads: [u64; 2],
    pub dy: [Raw; 2],
    pub x: [Raw; 2],
    pub dx: [Raw; 2],
    pub bdy: [Raw; 2],
    pub bx: [Raw; 2],
    pub bdx: [Raw; 2],
}

impl HeadBackward {
    /// Whether the head's dispatch pads k: tiled with a staged depth that the data gradient's k
    /// does not fill.
    pub fn pads(kernel: DenseKernel, data_grad: &Gemm) -> bool {
        matches!(kernel, DenseKernel::Tiled(t) if !data_grad.k.is_multiple_of(t.bk))
    }
}

/// The hidden layer's `PAIR` + `DUAL` + `BESIDE` backward as `WgpuBackend::backward_dual` prepared
/// it: its layer, rows, tile, uniform words (j0, j1, split, j2), bindings, grid width, and per
/// member the buffers it reads as output gradients (`dy`, `bdy`), reads (`reads`), writes apart
/// from the gradients (`writes`), and the parameter and gradient buffers.
pub(super) struct HiddenBackward<'a> {
    pub layer: Layer,
    pub rows: usize,
    pub tile: (u32, u32),
    pub kernel: DenseKernel,
    pub entry: &'static str,
    pub spec: &'a [(&'static str, SpecValue)],
    pub uni: &'a [u8],
    pub bufs: &'a [(u32, Access, &'a Raw)],
    pub width: u32,
    pub dy: [u64; 2],
    pub bdy: [u64; 2],
    pub reads: Vec<&'a Raw>,
    pub writes: Vec<&'a Raw>,
    pub params: [u64; 2],
    pub grads: [u64; 2],
}

/// SAC's soft losses as `WgpuBackend::soft_losses` prepares them: `reduce.wgsl` `soft_losses_grad`'s
/// parameter words after the critics' loss's 8, its `VALUE` / `POLICY` flags, its bindings (20..),
/// the ids of its log π, α and metrics, and the metrics slots it writes.
pub(super) struct SoftLosses {
    pub n: usize,
    pub words: [u32; 8],
    pub spec: [(&'static str, SpecValue); 2],
    pub bufs: Vec<(u32, Access, Raw)>,
    pub logp: u64,
    pub alpha: u64,
    pub metrics: u64,
    pub used: Vec<usize>,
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

impl Sample<'_> {
    /// The sample's parameters as a second sample (`policy.wgsl` `TWO`) and a forward's sample
    /// (`mlp.wgsl` `smp`, without the rows) read them: rows, A, the concat's stride and offset,
    /// seed, stream, step, the noise's first element.
    pub fn words(&self) -> [u32; 10] {
        let n = &self.noise;
        [
            u32_of(self.rows, "rows"),
            u32_of(self.act_dim, "act_dim"),
            u32_of(self.sa_stride, "stride"),
            u32_of(self.sa_off, "offset"),
            n.seed as u32,
            (n.seed >> 32) as u32,
            n.stream as u32,
            (n.stream >> 32) as u32,
            n.step,
            n.elem_offset,
        ]
    }
}

/// `bufs` as `dispatch` takes them.
fn refs(bufs: &[(u32, Access, Raw)]) -> Vec<(u32, Access, &Raw)> {
    bufs.iter().map(|(b, a, r)| (*b, *a, r)).collect()
}

impl HeldDispatch {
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
            Join::SoftLosses { .. } => self.tune.no_loss_soft,
            Join::SecondSample { .. } => self.tune.no_sample_pair,
            Join::Alpha { .. } => self.tune.no_alpha_join,
            Join::Adam { exp, .. } => (!exp || self.tune.no_exp_join) && self.tune.no_gather_join,
            Join::TanhBackward { .. } => self.tune.no_tanh_join,
            Join::Head(_) => !self.opts.head_join,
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
        self.dispatch(h.shader, h.entry, &h.spec, &h.params, &refs(&h.bufs), h.groups);
    }

    /// Whether the held dispatch is a rank-one head's backward ([`Join::Head`]).
    pub(super) fn holds_head(&self) -> bool {
        matches!(self.held_op.borrow().as_ref(), Some(HeldDispatch { join: Join::Head(_), .. }))
    }

    /// The held dispatch if `fits` it (taken), else `None` (it stays held).
    fn take_held(&self, fits: impl FnOnce(&HeldDispatch) -> bool) -> Option<HeldDispatch> {
        let mut held = self.held_op.borrow_mut();
        if held.as_ref().is_some_and(fits) { held.take() } else { None }
    }

    /// The dispatch of the soft losses `op`: beside the held-back critics' loss (taken) in
    /// workgroup 0 if that is held, writes other slots of the same metrics and is otherwise
    /// independent of `op`; else alone. Not recorded: the caller holds it.
    pub(super) fn soft_losses_dispatch(&self, op: SoftLosses) -> HeldDispatch {
        let SoftLosses { n, words: w, spec, bufs, logp, alpha, metrics, mut used } = op;
        let bindings = self.ctx.limits.max_storage_buffers_per_shader_stage >= LOSSES_BINDINGS;
        let reads: Vec<&Raw> = bufs.iter().filter(|b| b.1 == Access::Read).map(|b| &b.2).collect();
        let writes: Vec<&Raw> =
            bufs.iter().filter(|b| b.1 == Access::ReadWrite && b.2.id != metrics).map(|b| &b.2).collect();
        let held = self.take_held(|h| {
            bindings
                && matches!(h.join, Join::SoftLosses { metrics: m, slots } if m == metrics && !slots.iter().any(|s| used.contains(s)))
                && h.independent_of(&reads, &writes, &[])
        });
        // The critics' loss's specialisation, 8 parameter words and bindings, or the bare kernel's.
        let (mut all_spec, mut params, mut all_bufs, groups) = match held {
            Some(HeldDispatch { spec, params, bufs, join: Join::SoftLosses { slots, .. }, .. }) => {
                assert_eq!(params.len(), SOFT_PARAMS, "the critics' loss's parameters are RedParams' first 8 words");
                used.extend(slots);
                let mut spec = spec;
                spec.push(("CRITIC", 1u32.into()));
                (spec, params, bufs, 2)
            }
            Some(_) => unreachable!("taken as the critics' loss"),
            None => (self.reduce_spec().to_vec(), vec![0; SOFT_PARAMS], vec![], 1),
        };
        all_spec.extend(spec);
        all_spec.push(("SOFT", 1u32.into()));
        params.extend_from_slice(words(&w));
        all_bufs.extend(bufs);
        HeldDispatch {
            shader: "reduce.wgsl",
            entry: "soft_losses_grad",
            spec: all_spec,
            params,
            bufs: all_bufs,
            groups: (groups, 1, 1),
            join: Join::Alpha { n, logp, alpha, metrics, used },
        }
    }

    /// Record `s` in the dispatch of a held-back sample, if one is held and `s` is independent of
    /// it; `false` (nothing recorded) otherwise.
    pub(super) fn sample_beside_sample(&self, s: &Sample) -> bool {
        const WG: usize = SAMPLE_WG as usize;
        let max = self.ctx.limits.max_compute_workgroups_per_dimension as usize;
        let Some(h) = self.take_held(|h| {
            matches!(h.join, Join::SecondSample { rows } if rows.div_ceil(WG) + s.rows.div_ceil(WG) <= max)
                && h.independent_of(&[s.head], &s.outs, &[])
        }) else {
            return false;
        };
        let HeldDispatch { mut spec, mut params, bufs: held, join: Join::SecondSample { rows: rows1 }, .. } = h else {
            unreachable!("taken as a sample")
        };
        let g1 = rows1.div_ceil(WG);
        assert_eq!(params.len(), 48, "a sample's parameters are PolicyParams' 12 words");
        params.extend_from_slice(words(&s.words()));
        params.extend_from_slice(words(&[u32_of(g1, "workgroups"), 0]));
        spec.push(("TWO", 1u32.into()));
        let mut bufs = refs(&held);
        let [eps, a, logp, sa] = s.outs;
        bufs.extend([
            (10, Access::Read, s.head),
            (11, Access::ReadWrite, a),
            (12, Access::ReadWrite, logp),
            (13, Access::ReadWrite, eps),
            (14, Access::ReadWrite, sa),
        ]);
        let groups = (u32_of(g1 + s.rows.div_ceil(WG), "workgroups"), 1, 1);
        self.dispatch("policy.wgsl", "sample_into", &spec, &params, &bufs, groups);
        true
    }

    /// Record the temperature's loss `alpha_loss_grad(n, logp, alpha, H̄ = target_entropy,
    /// g_log_alpha, metrics, slot)` beside the held-back soft losses of the same `n`, log π, α and
    /// metrics (another slot), if those are held; `false` (nothing recorded) otherwise.
    pub(super) fn alpha_beside_soft_losses(
        &self,
        n: usize,
        [logp, alpha, metrics, g_log_alpha]: [&Raw; 4],
        target_entropy: f32,
        slot: usize,
    ) -> bool {
        let Some(h) = self.take_held(|h| {
            matches!(&h.join, Join::Alpha { n: hn, logp: l, alpha: a, metrics: m, used }
                if *hn == n && *l == logp.id && *a == alpha.id && *m == metrics.id && !used.contains(&slot))
                && h.independent_of(&[], &[g_log_alpha], &[])
        }) else {
            return false;
        };
        let HeldDispatch { shader, entry, mut spec, mut params, bufs: held, groups, .. } = h;
        // The soft losses' words 3 and 4: sl_alpha_slot and H̄.
        let at = SOFT_PARAMS + 4 * 3;
        params[at..at + 4].copy_from_slice(&u32_of(slot, "slot").to_le_bytes());
        params[at + 4..at + 8].copy_from_slice(&target_entropy.to_bits().to_le_bytes());
        spec.push(("ALPHA", 1u32.into()));
        let mut bufs = refs(&held);
        bufs.push((31, Access::ReadWrite, g_log_alpha));
        self.dispatch(shader, entry, &spec, &params, &bufs, (groups.0 + 1, 1, 1));
        true
    }

    /// Join `exp(n, src, dst)` to the held-back Adam dispatch that updates `src`, if that is held
    /// and `dst` is independent of it (held back again, for the next step's minibatch); `false`
    /// (nothing recorded) otherwise.
    pub(super) fn exp_in_adam(&self, n: usize, src: &Raw, dst: &Raw) -> bool {
        let member = |h: &HeldDispatch| match &h.join {
            Join::Adam { members, exp: true, .. } => members.iter().position(|&(p, len)| p == src.id && n <= len),
            _ => None,
        };
        let Some(h) = self.take_held(|h| {
            !self.tune.no_exp_join && n > 0 && member(h).is_some() && h.independent_of(&[src], &[dst], &[src.id])
        }) else {
            return false;
        };
        let j = member(&h).expect("taken for its member");
        let HeldDispatch { shader, entry, mut spec, mut params, mut bufs, groups, join } = h;
        let Join::Adam { members, workgroups, polyak, .. } = join else { unreachable!("taken as Adam") };
        let at = 4 * (8 + 4 * j + 3);
        params[at..at + 4].copy_from_slice(&u32_of(n, "n").to_le_bytes());
        spec.push(("EXP", 1u32.into()));
        bufs.push((21, Access::ReadWrite, dst.clone()));
        let join = Join::Adam { members, exp: false, workgroups, polyak };
        self.hold(HeldDispatch { shader, entry, spec, params, bufs, groups, join });
        true
    }

    /// Record the minibatch of `sample_and_gather` — `gather.wgsl`'s parameter words `words`, its
    /// index output `idx`, sources `srcs` and outputs `dsts`, `elems` invocations — in the
    /// workgroups after the held-back Adam dispatch's, if that is held, the minibatch is independent
    /// of it and the two kernels' bindings fit the device; `false` (nothing recorded) otherwise.
    pub(super) fn minibatch_in_adam(
        &self,
        words_: &[u32],
        idx: &Raw,
        srcs: &[&Raw],
        dsts: &[&Raw],
        elems: usize,
    ) -> bool {
        const GB: u32 = 22; // minibatch.wgsl's first binding after Adam's 21
        const FILLER: usize = 24; // dummies of unused outputs, after Adam's 20
        let limit = self.ctx.limits.max_storage_buffers_per_shader_stage as usize;
        // The minibatch binds idx, five or six sources, six to eight outputs.
        let (ns, nd) = (srcs.len().max(5), dsts.len().max(6));
        let fits = |h: &HeldDispatch| {
            let Join::Adam { polyak, .. } = &h.join else { return false };
            let targets_unbound = polyak.iter().filter(|p| !**p).count();
            h.bufs.len() - targets_unbound + 1 + ns + nd <= limit
        };
        let mut writes: Vec<&Raw> = dsts.to_vec();
        writes.push(idx);
        let Some(h) = self.take_held(|h| {
            !self.tune.no_gather_join
                && matches!(h.join, Join::Adam { .. })
                && srcs.len() <= 6
                && dsts.len() <= 8
                && fits(h)
                && h.independent_of(srcs, &writes, &[])
        }) else {
            return false;
        };
        let HeldDispatch { shader, entry, mut spec, mut params, bufs: held, join, .. } = h;
        let Join::Adam { workgroups, polyak, .. } = join else { unreachable!("taken as Adam") };
        assert_eq!(params.len(), 4 * 40, "Adam's parameters are AdamParams' 40 words");
        spec.push(("GATHER", 1u32.into()));
        spec.push(("GB", GB.into()));
        for (j, t) in ["T0", "T1", "T2", "T3"].into_iter().enumerate() {
            spec.push((t, u32::from(polyak[j]).into()));
        }
        spec.extend([("G_S5", ns > 5), ("G_D6", nd > 6), ("G_D7", nd > 7)].map(|(n, on)| (n, u32::from(on).into())));
        // Adam's bindings but the targets of members without one.
        let mut bufs: Vec<(u32, Access, &Raw)> = refs(&held)
            .into_iter()
            .filter(|(b, _, _)| !(b % 5 == 0 && (1..=20).contains(b) && !polyak[(*b / 5 - 1) as usize]))
            .collect();
        let fillers: Vec<Raw> = (dsts.len()..nd).map(|j| self.dummy(FILLER + j)).collect();
        bufs.push((GB, Access::ReadWrite, idx));
        for j in 0..ns {
            bufs.push((GB + 1 + j as u32, Access::Read, srcs.get(j).copied().unwrap_or(srcs[0])));
        }
        for j in 0..nd {
            let d = dsts.get(j).copied().unwrap_or_else(|| &fillers[j - dsts.len()]);
            bufs.push((GB + 7 + j as u32, Access::ReadWrite, d));
        }
        params.extend_from_slice(words(&[workgroups, 0, 0, 0]));
        params.extend_from_slice(words(words_));
        let total = workgroups as usize + elems.div_ceil(256);
        let groups =
            crate::gpu::grid_1d(u32_of(total, "workgroups"), self.ctx.limits.max_compute_workgroups_per_dimension);
        self.dispatch(shader, entry, &spec, &params, &bufs, groups);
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
        let HeldDispatch { shader, entry, mut spec, params, bufs: held, groups, .. } = h;
        spec.push(("TGB", 1u32.into()));
        let mut bufs = refs(&held);
        let [head, eps, a, _, g_logp] = t.ins;
        bufs.extend([
            (19, Access::Read, head),
            (20, Access::Read, eps),
            (21, Access::Read, a),
            (22, Access::Read, g_logp),
            (23, Access::ReadWrite, t.d_head),
        ]);
        self.dispatch(shader, entry, &spec, &params, &bufs, groups);
        true
    }

    /// Record the hidden layer's backward `hb` with the held-back head above it (`dense.wgsl`
    /// `HEAD`), if one is held whose data gradients are exactly what `hb` reads as its output
    /// gradients, through the same parameters into the same gradient buffers (another layer's
    /// elements), and `hb` is otherwise independent of it; `false` (nothing recorded) otherwise.
    pub(super) fn hidden_below_head(&self, hb: &HiddenBackward) -> bool {
        let disjoint = |a: &Layer, b: &Layer| {
            let end = |l: &Layer| l.bias_offset() + l.out_dim;
            end(a) <= b.offset || end(b) <= a.offset
        };
        let ids = |r: &[Raw; 2]| [r[0].id, r[1].id];
        let bindings = self.ctx.limits.max_storage_buffers_per_shader_stage >= HEAD_BINDINGS;
        let Some(h) = self.take_held(|h| {
            let Join::Head(hd) = &h.join else { return false };
            let shared: Vec<u64> = hd.dx.iter().chain(&hd.bdx).map(|r| r.id).collect();
            // `hd_a` reads the head's data gradient as row-major from element 0, masked, unscaled
            // by anything but α, with no bias, accumulation or ones column (bits 4–5: load orders).
            let g1 = &hd.jobs.1;
            let plain = g1.c_off == 0 && g1.c_sn == 1 && g1.flags & !(4 | 16 | 32) == 0;
            bindings
                && plain
                && hd.rows == hb.rows
                && hd.layer.in_dim == hb.layer.out_dim
                && disjoint(&hd.layer, &hb.layer)
                && ids(&hd.dx) == hb.dy
                && ids(&hd.bdx) == hb.bdy
                && hd.params == hb.params
                && hd.grads == hb.grads
                && h.independent_of(&hb.reads, &hb.writes, &shared)
        }) else {
            return false;
        };
        let Join::Head(hd) = h.join else { unreachable!("taken as a head") };
        let (bm, bn) = hb.tile;
        let (g0, g1) = hd.jobs;
        let gx3 = g0.n.div_ceil(bn);
        let t3 = gx3 * g0.m.div_ceil(super::job_rows(hb.kernel, bm, &g0));
        let width = hb.width + t3;
        if width > self.ctx.limits.max_compute_workgroups_per_dimension {
            self.record_held(&HeldDispatch { join: Join::Head(hd), ..h });
            return false;
        }
        let mut spec = hb.spec.to_vec();
        spec.push(("HEAD", 1u32.into()));
        if g0.is_ranged() || g1.is_ranged() {
            super::set_ranged(&mut spec, true); // (the hidden layer's products may keep k order)
        }
        // DualParams: the hidden layer's j0, j1, split, j2, then in TWO's member-1 fields the
        // head's weight gradient (job 3), data gradient and split.
        let mut uni = hb.uni.to_vec();
        uni.extend_from_slice(bytemuck::bytes_of(&g0));
        uni.extend_from_slice(bytemuck::bytes_of(&g1));
        uni.extend_from_slice(words(&[hb.width, gx3, u32::from(hd.pad), 0]));
        // The A bindings now hold the head's output gradients; the head's inputs and data
        // gradients follow.
        let a_of = [(1, &hd.dy[0]), (6, &hd.dy[1]), (13, &hd.bdy[0]), (16, &hd.bdy[1])];
        let mut bufs: Vec<(u32, Access, &Raw)> = hb
            .bufs
            .iter()
            .map(|&(b, a, r)| match a_of.iter().find(|(slot, _)| *slot == b) {
                Some((_, dy)) => (b, a, *dy),
                None => (b, a, r),
            })
            .collect();
        for (m, base) in [(0, 24u32), (1, 26)] {
            bufs.push((base, Access::Read, &hd.x[m]));
            bufs.push((base + 1, Access::ReadWrite, &hd.dx[m]));
            bufs.push((base + 4, Access::Read, &hd.bx[m]));
            bufs.push((base + 5, Access::ReadWrite, &hd.bdx[m]));
        }
        self.dispatch("dense.wgsl", hb.entry, &spec, &uni, &bufs, (width, 1, 2));
        true
    }
}
