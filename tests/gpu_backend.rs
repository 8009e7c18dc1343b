//! The generic backend test suite (src/backend/testsuite.rs), unchanged, against the wgpu backend:
//! once with the default (fused / tiled / tree-reduction) kernels and once with the simple
//! reference kernels (naive dense, sequential reductions). Skips with "SKIP: no wgpu adapter"
//! when there is none.

use asac_gpu::backend::wgpu::{KGroups, WgpuBackend, WgpuOptions};

mod default_kernels {
    use super::*;
    asac_gpu::backend_testsuite!(match WgpuBackend::for_tests(WgpuOptions::default()) {
        Some(b) => b,
        None => return,
    });
}

mod simple_kernels {
    use super::*;
    asac_gpu::backend_testsuite!(match WgpuBackend::for_tests(WgpuOptions::simple()) {
        Some(b) => b,
        None => return,
    });
}

/// With every weight gradient of k ≥ 8 split into k ranges (`dense.wgsl`'s k-split, which the
/// default options keep for k ≥ `SPLIT_MIN_K`, batches the suite does not reach): the same suite,
/// which holds each op to the f64 / CPU references within its tolerance and to its op chain
/// bitwise.
mod split_products {
    use super::*;
    asac_gpu::backend_testsuite!(
        match WgpuBackend::for_tests(WgpuOptions { split_min_k: 8, ..WgpuOptions::default() }) {
            Some(b) => b,
            None => return,
        }
    );
}

/// With the backward products in the ranged order and the k-group tiling
/// (`WgpuOptions::kgroups`; the suite's products of k ≥ 64 sum in ranges), the wide tilings'
/// forms too: the same suite.
mod kgroups {
    use super::*;
    asac_gpu::backend_testsuite!(match WgpuBackend::for_tests(WgpuOptions {
        kgroups: KGroups::All,
        kgroup_wide: true,
        ..WgpuOptions::default()
    }) {
        Some(b) => b,
        None => return,
    });
}

/// Every backward product in k order (`KGroups::Off`; the default ranges the thin ones and runs
/// them in k groups, beside k-order products in the same dispatches): the same suite.
mod k_order {
    use super::*;
    asac_gpu::backend_testsuite!(match WgpuBackend::for_tests(WgpuOptions {
        kgroups: KGroups::Off,
        ..WgpuOptions::default()
    }) {
        Some(b) => b,
        None => return,
    });
}

/// Every tiling of the fused MLP kernel (row tile × staged k depth) against the chain of layer
/// forwards, and in the K-set targets, bitwise: they all sum k in the same order. A tiling that
/// does not fit this device's workgroup memory is reported and skipped.
#[test]
fn fused_mlp_every_tiling() {
    use asac_gpu::backend::MlpLayout;
    use asac_gpu::backend::testsuite;
    use asac_gpu::backend::wgpu::{MLP_BKS, MLP_ROWS};
    let wide = MlpLayout::new(vec![11, 256, 256, 1]);
    let narrow = MlpLayout::new(vec![14, 64, 40, 1]);
    for r in MLP_ROWS {
        for bk in MLP_BKS {
            let Some(b) = WgpuBackend::for_tests(WgpuOptions { mlp_tile: Some((r, bk)), ..WgpuOptions::default() })
            else {
                return;
            };
            // Shapes of the suite whose tiling does not fit fall back to the chain; say so.
            if b.fused_mlp_tile(&narrow, 40, 1) != Some((r, bk)) {
                eprintln!("SKIP: fused MLP tiling R={r} BK={bk} does not fit this device's workgroup memory");
                continue;
            }
            if b.fused_mlp_tile(&wide, 40, 1) != Some((r, bk)) {
                eprintln!("fused MLP tiling R={r} BK={bk}: checked at hidden widths ≤ 64 only (256 does not fit)");
            }
            testsuite::mlp_forward_tapes(&b);
            testsuite::averaged_value_target(&b);
            testsuite::averaged_twin_q_target(&b);
        }
    }
    // Each layout the other way from the default — the activation tile read four k at a time or
    // one (`HV`), padded or not (`HPAD`), warps four row groups wide or one (`WT`), weights staged
    // by vec4 or scalar stores (`WV`), the thin head's staged outputs skewed or not (`HSK`), a
    // hidden tile's loads under one branch on the binding or one per four (`SW`) — and all of
    // them off and all on, at the default tiling.
    let d = WgpuOptions::default();
    let (quad, pad, wt, wv, hsk) = (d.mlp_quad, d.mlp_pad, d.mlp_warp_tile, d.mlp_vec_stage, d.mlp_head_skew);
    let all = |v: bool| WgpuOptions {
        mlp_quad: v,
        mlp_pad: v,
        mlp_warp_tile: v,
        mlp_vec_stage: v,
        mlp_head_skew: v,
        mlp_tile_switch: v,
        ..d
    };
    for o in [
        WgpuOptions { mlp_quad: !quad, ..d },
        WgpuOptions { mlp_pad: !pad, ..d },
        WgpuOptions { mlp_warp_tile: !wt, ..d },
        WgpuOptions { mlp_vec_stage: !wv, ..d },
        WgpuOptions { mlp_head_skew: !hsk, ..d },
        WgpuOptions { mlp_tile_switch: !d.mlp_tile_switch, ..d },
        all(false),
        all(true),
    ] {
        let Some(b) = WgpuBackend::for_tests(o) else {
            return;
        };
        testsuite::mlp_forward_tapes(&b);
        testsuite::averaged_value_target(&b);
    }
}

/// The forwards of `mlp_forwards_in_sequence` merge where they may: the policy/value pair alone
/// (the next forward reads its policy head), then that forward, the critic pair and the K target
/// sets in one dispatch — two fewer than with merging off — with the same values (and those of
/// the run with a flush after every op, which the body checks).
#[test]
fn fused_mlp_forwards_merge() {
    use asac_gpu::backend::Backend;
    use asac_gpu::backend::testsuite;
    let mut counts = vec![];
    let mut outs = vec![];
    for merge in [true, false] {
        let Some(b) = WgpuBackend::for_tests(WgpuOptions { merge, ..WgpuOptions::default() }) else {
            return;
        };
        let d0 = b.dispatch_count().unwrap();
        outs.push(testsuite::mlp_forwards_in_sequence(&b));
        counts.push(b.dispatch_count().unwrap() - d0);
    }
    assert_eq!(outs[0], outs[1], "merged forwards differ from unmerged ones");
    // Both runs of the test body (back to back, then with a flush after every op) are counted.
    assert_eq!(counts[1] - counts[0], 2, "dispatches with merging {} vs without {}", counts[0], counts[1]);
}

/// An averaged target followed by the critics' loss on its y, at the learner's shapes, records
/// two dispatches: the K sets' forward and the loss that forms y itself (`reduce.wgsl`
/// `half_mse_grad_pair` with `SETS`); SAC-v2's twin target the same. Values: the suite's
/// `critic_loss_after_averaged_target`.
#[test]
fn averaged_target_joins_critic_loss() {
    use asac_gpu::backend::{Backend, MlpLayout};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (rows, obs, act, k) = (256, 11, 3, 10);
    let buf = |n: usize| b.alloc(n);
    let (r, d, logp2, alpha, pred) = (buf(rows), buf(rows), buf(rows), buf(1), [buf(rows), buf(rows)]);
    let (mut y, mut g0, mut g1, mut met) = (buf(rows), buf(rows), buf(rows), buf(4));
    for twin in [false, true] {
        let net = MlpLayout::with_hidden(if twin { obs + act } else { obs }, &[256, 256], 1);
        let (t, ring, x) =
            ([buf(net.n_params()), buf(net.n_params())], buf(2 * k * net.n_params()), buf(rows * (obs + act)));
        let d0 = b.dispatch_count().unwrap();
        if twin {
            let mut sets = vec![[(&t[0], 0), (&t[1], 0)]];
            sets.extend((1..k).map(|i| [(&ring, (2 * i - 2) * net.n_params()), (&ring, (2 * i - 1) * net.n_params())]));
            b.averaged_twin_q_target(&net, &sets, &x, &logp2, &alpha, &r, &d, 0.99, rows, &mut y);
        } else {
            let mut sets = vec![(&t[0], 0)];
            sets.extend((1..k).map(|i| (&ring, (i - 1) * net.n_params())));
            b.averaged_value_target(&net, &sets, &x, &r, &d, 0.99, rows, &mut y);
        }
        b.half_mse_grad_pair(rows, [&pred[0], &pred[1]], &y, [&mut g0, &mut g1], &mut met, [0, 1]);
        let n = b.dispatch_count().unwrap() - d0;
        assert_eq!(n, 2, "averaged target (twin {twin}) and the critics' loss: {n} dispatches");
    }
}

/// The critics' loss followed by SAC-v1's soft losses and the temperature's loss, at the
/// learner's shapes, is ONE dispatch (`reduce.wgsl` `soft_losses_grad` with `CRITIC` and
/// `ALPHA`), on a given target and on the averaged target the loss forms; soft losses that write
/// what the loss reads, or into its metrics slot, are not joined. Values: the suite's
/// `soft_losses_after_critic_loss`.
#[test]
fn soft_losses_join_critic_loss() {
    use asac_gpu::backend::{Backend, MlpLayout};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (rows, obs, k) = (256, 17, 10);
    let buf = |n: usize| b.alloc(n);
    let (r, d, target, mut pred, v) = (buf(rows), buf(rows), buf(rows), [buf(rows), buf(rows)], buf(rows));
    let (q1, q2, logp, alpha) = (buf(rows), buf(rows), buf(rows), buf(1));
    let (mut y, mut g0, mut g1, mut met) = (buf(rows), buf(rows), buf(rows), buf(8));
    let (mut vt, mut dv, mut gq1, mut gq2, mut glp, mut g_alpha) =
        (buf(rows), buf(rows), buf(rows), buf(rows), buf(rows), buf(1));
    let net = MlpLayout::with_hidden(obs, &[256, 256], 1);
    let (t, ring, s2) = (buf(net.n_params()), buf(k * net.n_params()), buf(rows * obs));
    for (averaged, clash) in [(false, 0), (true, 0), (false, 1), (true, 2)] {
        let d0 = b.dispatch_count().unwrap();
        let y_in = if averaged {
            let mut sets = vec![(&t, 0)];
            sets.extend((1..k).map(|i| (&ring, (i - 1) * net.n_params())));
            b.averaged_value_target(&net, &sets, &s2, &r, &d, 0.99, rows, &mut y);
            &y
        } else {
            &target
        };
        b.half_mse_grad_pair(rows, [&pred[0], &pred[1]], y_in, [&mut g0, &mut g1], &mut met, [0, 1]);
        // clash 1: the soft losses' target overwrites the critics' first prediction; clash 2: their
        // value loss goes to the critics' first slot.
        let vt_out = if clash == 1 { &mut pred[0] } else { &mut vt };
        let slots = [if clash == 2 { 0 } else { 2 }, 3];
        let soft = (&q1, &q2, &logp, &alpha);
        b.value_and_policy_loss_grad(
            rows,
            &v,
            soft,
            (vt_out, &mut dv),
            (&mut gq1, &mut gq2, &mut glp),
            &mut met,
            slots,
        );
        b.alpha_loss_grad(rows, &logp, &alpha, -3.0, &mut g_alpha, &mut met, 4);
        let n = b.dispatch_count().unwrap() - d0;
        let want = if clash > 0 { 2 } else { 1 } + u64::from(averaged);
        assert_eq!(n, want, "averaged {averaged} clash {clash}: the three losses take {n} dispatches");
    }
}

/// The policy sample of a held-back policy forward's head is drawn in that forward's dispatch
/// (`mlp.wgsl` `SAMPLE`), also when the critics' forward shares it (SAC-v1's first group, 16
/// output bindings), and SAC-v2's two samples of π on s' and on s both; not when the head is too
/// wide for the per-output path, nor when the sample writes what the forward reads, nor a second
/// sample of the same head. Values: the suite's `policy_sample_after_forward`.
#[test]
fn policy_sample_joins_its_forward() {
    use asac_gpu::backend::{Backend, MlpLayout, NoiseAt};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (rows, obs) = (256, 17);
    let noise = NoiseAt { seed: 1, stream: 2, step: 3, elem_offset: 0 };
    // (A, the critics beside, the sample writes the forward's input, a second sample (0: none,
    // 1: of the same head, 2: SAC-v2's, of π on s' — V's place), dispatches)
    let cases = [
        (6, true, false, 0, 1),
        (6, false, false, 0, 1),
        (17, false, false, 0, 2),
        (6, false, true, 0, 2),
        (6, true, false, 1, 2),
        (6, false, false, 2, 1),
    ];
    for (na, critics, clash, second, want) in cases {
        let pi = MlpLayout::with_hidden(obs + na, &[256, 256], 2 * na);
        let (v, q) =
            (MlpLayout::with_hidden(obs + na, &[256, 256], 1), MlpLayout::with_hidden(obs + na, &[256, 256], 1));
        let buf = |n: usize| b.alloc(n);
        let tape = |net: &MlpLayout| -> Vec<_> { net.layers().map(|l| buf(rows * l.out_dim)).collect() };
        let (ppi, pv, pq) = (buf(pi.n_params()), buf(v.n_params()), [buf(q.n_params()), buf(q.n_params())]);
        let (s, s2, sa) = (buf(rows * (obs + na)), buf(rows * (obs + na)), buf(rows * (obs + na)));
        let (mut tpi, mut tv, mut tq0, mut tq1, mut tpi2) = (tape(&pi), tape(&v), tape(&q), tape(&q), tape(&pi));
        let (mut spa, mut s2a2) = (buf(rows * (obs + na)), buf(rows * (obs + na)));
        let mut outs = [buf(rows * na), buf(rows * na), buf(rows), buf(rows * na), buf(rows * na), buf(rows)];
        let d0 = b.dispatch_count().unwrap();
        if critics {
            b.mlp_forward_pair(&q, [&pq[0], &pq[1]], &sa, rows, [&mut tq0, &mut tq1]);
        }
        let x = if clash { &spa } else { &s };
        if second == 2 {
            b.mlp_forward(&pi, &ppi, &s2, rows, &mut tpi2);
            b.mlp_forward(&pi, &ppi, x, rows, &mut tpi);
        } else {
            b.mlp_forward_two([&pi, &v], [&ppi, &pv], x, rows, [&mut tpi, &mut tv]);
        }
        let [e, a, lp, e2, a2, lp2] = &mut outs;
        let head = &tpi[pi.n_layers() - 1];
        if second == 2 {
            b.sample_policy_into(rows, na, &tpi2[pi.n_layers() - 1], noise, e2, a2, lp2, (&mut s2a2, obs + na, obs));
        }
        b.sample_policy_into(rows, na, head, noise, e, a, lp, (&mut spa, obs + na, obs));
        if second == 1 {
            b.sample_policy_into(rows, na, head, noise, e2, a2, lp2, (&mut s2a2, obs + na, obs));
        }
        b.flush();
        let n = b.dispatch_count().unwrap() - d0;
        assert_eq!(n, want, "A {na} critics {critics} clash {clash} second {second}: {n} dispatches");
    }
}

/// Two independent policy samples back to back (SAC-v2's a' and ã) are ONE dispatch
/// (`policy.wgsl` `sample_into` with `TWO`); a second that reads what the first writes is not
/// joined. Values: the suite's `policy_samples_back_to_back`.
#[test]
fn policy_samples_share_a_dispatch() {
    use asac_gpu::backend::{Backend, NoiseAt};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (rows, obs, na) = (256, 17, 6);
    let buf = |n: usize| b.alloc(n);
    let heads = [buf(rows * 2 * na), buf(rows * 2 * na)];
    let mut o1 = [buf(rows * na), buf(rows * na), buf(rows), buf(rows * 2 * na)];
    let mut o2 = [buf(rows * na), buf(rows * na), buf(rows), buf(rows * (obs + na))];
    let noise = NoiseAt { seed: 1, stream: 2, step: 3, elem_offset: 0 };
    for (dependent, want) in [(false, 1), (true, 2)] {
        let d0 = b.dispatch_count().unwrap();
        let [e1, a1, l1, s1] = &mut o1;
        b.sample_policy_into(rows, na, &heads[0], noise, e1, a1, l1, (s1, 2 * na, 0));
        let head2 = if dependent { &*s1 } else { &heads[1] };
        let [e2, a2, l2, s2] = &mut o2;
        b.sample_policy_into(rows, na, head2, noise, e2, a2, l2, (s2, obs + na, obs));
        let n = b.dispatch_count().unwrap() - d0;
        assert_eq!(n, want, "two policy samples (the second dependent {dependent}): {n} dispatches");
    }
}

/// The temperature's loss after the soft losses on the same log π and α is ONE dispatch with them
/// (`reduce.wgsl` `soft_losses_grad` with `ALPHA`); on another log π it is not. Values: the suite's
/// `temperature_loss_after_soft_losses`.
#[test]
fn temperature_loss_joins_soft_losses() {
    use asac_gpu::backend::Backend;
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let n = 256;
    let buf = || b.alloc(n);
    let (q1, q2, logp, other, alpha) = (buf(), buf(), buf(), buf(), b.alloc(1));
    let (mut g1, mut g2, mut gl, mut met, mut g_alpha) = (buf(), buf(), buf(), b.alloc(6), b.alloc(1));
    for (of_other, want) in [(false, 1), (true, 2)] {
        let d0 = b.dispatch_count().unwrap();
        b.policy_loss_grad(n, &q1, &q2, &logp, &alpha, &mut g1, &mut g2, &mut gl, &mut met, 3);
        b.alpha_loss_grad(n, if of_other { &other } else { &logp }, &alpha, -2.0, &mut g_alpha, &mut met, 4);
        let n = b.dispatch_count().unwrap() - d0;
        assert_eq!(n, want, "the soft losses and the temperature's (another log π {of_other}): {n} dispatches");
    }
}

/// exp of a network's new parameters after the Adam step on it (the learned α) is ONE dispatch
/// with Adam (`adam.wgsl` `EXP`); exp of another buffer is not. Values: the suite's
/// `exp_after_adam`.
#[test]
fn temperature_exp_joins_adam() {
    use asac_gpu::backend::{AdamSet, AdamStep, Backend};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let mut nets: Vec<[_; 4]> = [1000, 1].map(|n| [b.alloc(n), b.alloc(n), b.alloc(n), b.alloc(n)]).into();
    let (other, mut alpha) = (b.alloc(1), b.alloc(1));
    for (of_other, want) in [(false, 1), (true, 2)] {
        let d0 = b.dispatch_count().unwrap();
        let mut sets: Vec<AdamSet<'_, WgpuBackend>> =
            nets.iter_mut().map(|[p, g, m, v]| AdamSet { p, g: &*g, m, v, polyak: None }).collect();
        b.adam_many(&mut sets, AdamStep::new(3e-4, 0.9, 0.999, 1e-8, 1));
        drop(sets);
        b.exp(1, if of_other { &other } else { &nets[1][0] }, &mut alpha);
        let n = b.dispatch_count().unwrap() - d0;
        assert_eq!(n, want, "Adam and exp (of another buffer {of_other}): {n} dispatches");
    }
}

/// The next step's minibatch after Adam is ONE dispatch with it (`adam.wgsl` `GATHER`): SAC-v1's
/// (four networks, one Polyak target; six outputs) and SAC-v2's (two targets, the temperature's
/// exp; seven outputs); a minibatch that reads what Adam writes is not. In a learner, every step
/// of an update but the first is then one dispatch fewer, for either variant. Values: the suite's
/// `minibatch_after_adam`.
#[test]
fn minibatch_joins_adam() {
    use asac_gpu::backend::{AdamSet, AdamStep, Backend, GatherInto};
    use asac_gpu::learner::{AlphaMode, Learner, LearnerConfig, Variant};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (rows, cap, o, na) = (256, 1000, 11, 3);
    let mut nets: Vec<[_; 5]> = [70_000, 70_000, 68_000, 1].map(|n| [(); 5].map(|_| b.alloc(n))).into();
    let (obs, act, rew, next, term) =
        (b.alloc(cap * o), b.alloc(cap * na), b.alloc(cap), b.alloc(cap * o), b.alloc(cap));
    let mut outs: Vec<_> = [o, o + na, o + na, 1, o, 1, o + na].map(|w| b.alloc(rows * w)).into();
    let (mut idx, mut alpha) = (b.alloc_idx(rows), b.alloc(1));
    for (v2, of_params, want) in [(false, false, 1), (true, false, 1), (false, true, 2)] {
        let d0 = b.dispatch_count().unwrap();
        let mut sets: Vec<AdamSet<'_, WgpuBackend>> = nets
            .iter_mut()
            .enumerate()
            .map(|(j, [p, g, m, v, t])| {
                let target = if v2 { j < 2 } else { j == 3 };
                AdamSet { p, g: &*g, m, v, polyak: target.then_some((t, 0.005)) }
            })
            .collect();
        b.adam_many(&mut sets, AdamStep::new(3e-4, 0.9, 0.999, 1e-8, 1));
        drop(sets);
        if v2 {
            b.exp(1, &nets[3][0], &mut alpha);
        }
        let s_src = if of_params { &nets[2][0] } else { &obs };
        let n_outs = if v2 { 7 } else { 6 };
        let [s, sa, spa, r, s2, d, s2a2] = &mut outs[..] else { unreachable!() };
        let mut g = vec![
            GatherInto { dst: s, stride: o, from: vec![(s_src, o, 0)] },
            GatherInto { dst: sa, stride: o + na, from: vec![(&obs, o, 0), (&act, na, o)] },
            GatherInto { dst: spa, stride: o + na, from: vec![(&obs, o, 0)] },
            GatherInto { dst: r, stride: 1, from: vec![(&rew, 1, 0)] },
            GatherInto { dst: s2, stride: o, from: vec![(&next, o, 0)] },
            GatherInto { dst: d, stride: 1, from: vec![(&term, 1, 0)] },
            GatherInto { dst: s2a2, stride: o + na, from: vec![(&next, o, 0)] },
        ];
        g.truncate(n_outs);
        b.sample_and_gather(3, 1, cap as u32, rows, &mut idx, &mut g);
        drop(g);
        let n = b.dispatch_count().unwrap() - d0; // counts what is held back too
        assert_eq!(n, want, "Adam and the minibatch (SAC-v2 {v2}, reading Adam's output {of_params}): {n} dispatches");
    }
    drop((nets, outs));
    for (variant, alpha_mode) in [(Variant::V1, AlphaMode::Fixed), (Variant::V2, AlphaMode::Auto)] {
        let cfg = LearnerConfig {
            variant,
            alpha_mode,
            k: 1,
            hidden: vec![32, 32],
            batch_size: 32,
            ..LearnerConfig::default()
        };
        let mut l = Learner::new(WgpuBackend::for_tests(WgpuOptions::default()).unwrap(), cfg, 6, 3, 1).unwrap();
        let r = asac_gpu::learner::testsuite::random_replay(l.backend(), 300, 6, 3, 2);
        let count = |l: &mut Learner<WgpuBackend>, steps| {
            let d0 = l.backend().dispatch_count().unwrap();
            l.update(&r, steps);
            l.backend().dispatch_count().unwrap() - d0
        };
        count(&mut l, 2);
        let (one, three) = (count(&mut l, 1), count(&mut l, 3));
        // A lone step also records its minibatch and the last step's means.
        assert_eq!(three - one, 2 * (one - 2), "{variant:?}: an update of one step ({one}), of three ({three})");
    }
}

/// With [`WgpuOptions::head_join`] (off by default), the twin critics' backward through their
/// rank-one heads (beside Q(s, ã)'s), then the hidden layer's below through exactly those data
/// gradients, is ONE dispatch at the learner's shapes (`dense.wgsl` `HEAD`); a hidden layer
/// reading another output gradient is not joined, and nothing is with the default options. In a
/// learner the join takes a step from 10 to 9 dispatches for either variant (`learner_gpu`).
/// Values: the suite's `hidden_backward_after_head`, in `head_join_values`.
#[test]
fn critic_heads_join_the_hidden_layer() {
    let Some(b) = WgpuBackend::for_tests(WgpuOptions { head_join: true, ..WgpuOptions::default() }) else { return };
    heads_then_hidden_layer(&b, [1, 2]);
    heads_then_hidden_layer(&WgpuBackend::for_tests(WgpuOptions::default()).unwrap(), [2, 2]);
}

/// The suite's head-then-hidden-layer backward with the head join on: the joined dispatch's
/// values against the CPU's and the f64 references (the default suite runs them apart).
#[test]
fn head_join_values() {
    let Some(b) = WgpuBackend::for_tests(WgpuOptions { head_join: true, ..WgpuOptions::default() }) else { return };
    asac_gpu::backend::testsuite::hidden_backward_after_head(&b);
}

/// The heads' backward then the hidden layer's through their data gradients (`want[0]`
/// dispatches) and through another output gradient (`want[1]`).
fn heads_then_hidden_layer(b: &WgpuBackend, want: [u64; 2]) {
    use asac_gpu::backend::{Backend, DataGradPair, MlpLayout};
    let (rows, h) = (256, 256);
    let net = MlpLayout::with_hidden(14, &[h, h], 1);
    let (mid, head) = (net.layer(1), net.layer(2));
    let p = [b.alloc(net.n_params()), b.alloc(net.n_params())];
    let mut g = [b.alloc(net.n_params()), b.alloc(net.n_params())];
    let m = |n: usize| [b.alloc(rows * n), b.alloc(rows * n)];
    let (x1, x2, dq, bx1, bx2, gq) = (m(h), m(h), m(1), m(h), m(h), m(1));
    let (mut d2, mut d1, mut e2, mut e1, other) = (m(h), m(h), m(h), m(h), m(h));
    for (another, want) in [(false, want[0]), (true, want[1])] {
        let d0 = b.dispatch_count().unwrap();
        let [ga, gb] = &mut g;
        let [d2a, d2b] = &mut d2;
        let [e2a, e2b] = &mut e2;
        let beside = DataGradPair { dy: [&gq[0], &gq[1]], relu_input: [&bx2[0], &bx2[1]], dx: [&mut *e2a, &mut *e2b] };
        b.linear_backward_pair_beside(
            head,
            [&p[0], &p[1]],
            [&x2[0], &x2[1]],
            [&dq[0], &dq[1]],
            rows,
            [&mut *ga, &mut *gb],
            [&mut *d2a, &mut *d2b],
            beside,
        );
        let dy = if another { [&other[0], &other[1]] } else { [&*d2a, &*d2b] };
        let [d1a, d1b] = &mut d1;
        let [e1a, e1b] = &mut e1;
        let beside = DataGradPair { dy: [&*e2a, &*e2b], relu_input: [&bx1[0], &bx1[1]], dx: [&mut *e1a, &mut *e1b] };
        b.linear_backward_pair_beside(
            mid,
            [&p[0], &p[1]],
            [&x1[0], &x1[1]],
            dy,
            rows,
            [&mut *ga, &mut *gb],
            [&mut *d1a, &mut *d1b],
            beside,
        );
        let n = b.dispatch_count().unwrap() - d0;
        assert_eq!(
            n, want,
            "the heads' and the hidden layer's backward (another output gradient {another}): {n} dispatches"
        );
    }
}

/// After a download (the GPU has drained) the recorded work is submitted after 16 dispatches,
/// then after 32, 64, … up to the arena's 256, so the GPU starts on an update's first gradient
/// step at once; the values do not depend on where the submissions fall (the bitwise learner
/// tests cross many of them).
#[test]
fn first_submit_after_a_download_comes_early() {
    use asac_gpu::backend::Backend;
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (mut x, one) = (b.alloc(4), b.alloc(4));
    let mut submits_after = |dispatches: usize| {
        let s0 = b.submit_count();
        for _ in 0..dispatches {
            b.add_assign(4, &mut x, &one);
        }
        b.submit_count() - s0
    };
    let _ = b.download(&one);
    assert_eq!(submits_after(15), 0, "no submit before the 16th dispatch");
    assert_eq!(submits_after(1), 0, "the 16th dispatch is recorded, then submitted by the 17th");
    assert_eq!(submits_after(1), 1, "a submit after 16 dispatches");
    assert_eq!(submits_after(32), 1, "then after 32");
    assert_eq!(submits_after(64 + 128 + 256 + 256), 4, "64, 128, then every 256");
    let _ = b.download(&one);
    assert_eq!(submits_after(17), 1, "early again after the next download");
}

/// A download is ONE submission — the recorded work with the copy into the backend's readback
/// buffer at its end — and makes no buffer once that buffer is big enough (it grows to a power
/// of two); the values are those of the work recorded before it, whatever was downloaded last.
#[test]
fn a_download_is_one_submission() {
    use asac_gpu::backend::Backend;
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (mut x, mut big) = (b.alloc(3), b.alloc(1000));
    b.upload(&mut x, 0, &[1.0, 2.0, 3.0]);
    b.upload(&mut big, 0, &(0..1000).map(|i| i as f32).collect::<Vec<_>>());
    let (one, mut half) = (b.alloc(3), b.alloc(3));
    b.upload(&mut half, 0, &[0.5; 3]);
    b.copy(&half, &mut x);
    let s0 = b.submit_count();
    assert_eq!(b.download(&x), vec![0.5; 3], "the recorded copy is in the download");
    assert_eq!(b.submit_count() - s0, 1, "the recorded work and the copy: one submission");
    let made = b.objects_made();
    let grown: Vec<f32> = b.download(&big);
    assert_eq!(grown, (0..1000).map(|i| i as f32).collect::<Vec<_>>(), "a larger download after a smaller one");
    assert_eq!(b.objects_made().0, made.0 + 1, "the readback buffer grew once");
    b.add_assign(3, &mut x, &one);
    let s1 = b.submit_count();
    assert_eq!(b.download(&x), vec![0.5; 3], "a smaller one after a larger one (adding zeros)");
    assert_eq!(b.download(&big)[999], 999.0);
    assert_eq!((b.submit_count() - s1, b.objects_made().0), (2, made.0 + 1), "two downloads, no buffer made");
}

/// `submit_times` (bench-update's split of the host's time) starts from zero at
/// `profile_reset` and grows with every submission, in both phases.
#[test]
fn submit_times_count_every_submission() {
    use asac_gpu::backend::Backend;
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (mut x, one) = (b.alloc(4), b.alloc(4));
    b.add_assign(4, &mut x, &one);
    b.profile_reset();
    let phases = |b: &WgpuBackend| b.submit_times().unwrap().iter().map(|p| p.1).collect::<Vec<f64>>();
    assert_eq!(phases(&b), vec![0.0, 0.0], "zero after the reset");
    b.add_assign(4, &mut x, &one);
    let _ = b.download(&x);
    let after = phases(&b);
    assert!(after.iter().all(|&t| t > 0.0), "both phases timed: {:?}", b.submit_times());
    let _ = b.download(&x);
    assert!(phases(&b).iter().zip(&after).all(|(n, a)| n > a), "a second submission adds to both");
}

/// `linear_backward_pair_beside` records the pair's weight and data gradients and the second
/// batch's data gradient as ONE dispatch (`dense.wgsl` `DUAL` + `BESIDE`) for the layer shapes
/// of the critics' backward (a hidden layer and the 1-output head); the values are checked
/// bitwise against the separate ops by the suite's `layer_backward_fused`.
#[test]
fn backward_beside_is_one_dispatch() {
    use asac_gpu::backend::{Backend, DataGradPair, Layer};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    for (rows, ni, no) in [(256usize, 64usize, 64usize), (70, 64, 40), (37, 48, 1)] {
        let layer = Layer { in_dim: ni, out_dim: no, offset: 0 };
        let buf = |n: usize| b.alloc(n);
        let (p, x, dy, x2, dy2) = (
            [buf(layer.n_params()), buf(layer.n_params())],
            [buf(rows * ni), buf(rows * ni)],
            [buf(rows * no), buf(rows * no)],
            [buf(rows * ni), buf(rows * ni)],
            [buf(rows * no), buf(rows * no)],
        );
        let (mut g, mut dx, mut dx2) = (
            [buf(layer.n_params()), buf(layer.n_params())],
            [buf(rows * ni), buf(rows * ni)],
            [buf(rows * ni), buf(rows * ni)],
        );
        let d0 = b.dispatch_count().unwrap();
        let [g0, g1] = &mut g;
        let [e0, e1] = &mut dx;
        let [f0, f1] = &mut dx2;
        b.linear_backward_pair_beside(
            layer,
            [&p[0], &p[1]],
            [&x[0], &x[1]],
            [&dy[0], &dy[1]],
            rows,
            [g0, g1],
            [e0, e1],
            DataGradPair { dy: [&dy2[0], &dy2[1]], relu_input: [&x2[0], &x2[1]], dx: [f0, f1] },
        );
        let n = b.dispatch_count().unwrap() - d0;
        assert_eq!(n, 1, "linear_backward_pair_beside {rows}x{ni}->{no}: {n} dispatches");
    }
}

/// `linear_backward_two` records π's and V's heads (different output widths, one input width)
/// as ONE dispatch (`dense.wgsl` `DUAL` + `PAIR` + `TWO`); values: the suite's
/// `layer_backward_fused`.
#[test]
fn backward_two_heads_is_one_dispatch() {
    use asac_gpu::backend::{Backend, Layer};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let rows = 256;
    let layers = [Layer { in_dim: 256, out_dim: 12, offset: 0 }, Layer { in_dim: 256, out_dim: 1, offset: 0 }];
    let p = layers.map(|l| b.alloc(l.n_params()));
    let x = [b.alloc(rows * 256), b.alloc(rows * 256)];
    let dy = layers.map(|l| b.alloc(rows * l.out_dim));
    let mut g = layers.map(|l| b.alloc(l.n_params()));
    let mut dx = [b.alloc(rows * 256), b.alloc(rows * 256)];
    let d0 = b.dispatch_count().unwrap();
    let ([g0, g1], [e0, e1]) = (&mut g, &mut dx);
    b.linear_backward_two(layers, [&p[0], &p[1]], [&x[0], &x[1]], [&dy[0], &dy[1]], rows, [g0, g1], [e0, e1]);
    let n = b.dispatch_count().unwrap() - d0;
    assert_eq!(n, 1, "linear_backward_two of the heads: {n} dispatches");
}

/// `linear_backward_params_pair_and_sum` records the critics' input-layer weight gradients and the
/// summed action gradient of the second batch as ONE dispatch (`DUAL` + `BESIDE` + `SUM`) at the
/// learner's shapes, and the tanh-Gaussian backward of that summed gradient joins it (`TGB`);
/// one of another g_a does not. Values: the suite's `layer_backward_fused` and
/// `tanh_backward_after_action_gradient`.
#[test]
fn input_layer_beside_sum_is_one_dispatch() {
    use asac_gpu::backend::{Backend, Layer};
    let Some(b) = WgpuBackend::for_tests(WgpuOptions::default()) else { return };
    let (rows, obs, act, hidden) = (256, 17, 6, 256);
    let layer = Layer { in_dim: obs + act, out_dim: hidden, offset: 0 };
    let p = [b.alloc(layer.n_params()), b.alloc(layer.n_params())];
    let x = [b.alloc(rows * (obs + act)), b.alloc(rows * (obs + act))];
    let dy = [b.alloc(rows * hidden), b.alloc(rows * hidden)];
    let dy2 = [b.alloc(rows * hidden), b.alloc(rows * hidden)];
    let mut g = [b.alloc(layer.n_params()), b.alloc(layer.n_params())];
    let mut out = b.alloc(rows * act);
    let (head, eps, a, g_logp) = (b.alloc(rows * 2 * act), b.alloc(rows * act), b.alloc(rows * act), b.alloc(rows));
    let (other, mut d_head) = (b.alloc(rows * act), b.alloc(rows * 2 * act));
    // (a tanh-Gaussian backward after it, of another g_a, dispatches)
    for (tanh, of_other, want) in [(false, false, 1), (true, false, 1), (true, true, 2)] {
        let d0 = b.dispatch_count().unwrap();
        let [g0, g1] = &mut g;
        let sum = ([&dy2[0], &dy2[1]], obs, act, &mut out);
        b.linear_backward_params_pair_and_sum(
            layer,
            [&p[0], &p[1]],
            [&x[0], &x[1]],
            [&dy[0], &dy[1]],
            rows,
            [g0, g1],
            sum,
        );
        if tanh {
            let g_a = if of_other { &other } else { &out };
            b.tanh_gaussian_backward(rows, act, &head, &eps, &a, g_a, &g_logp, &mut d_head);
        }
        let n = b.dispatch_count().unwrap() - d0;
        assert_eq!(
            n, want,
            "the input layer's backward, tanh backward {tanh} (of another g_a {of_other}): {n} dispatches"
        );
    }
}
