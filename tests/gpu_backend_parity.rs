//! The wgpu backend against the CPU backend on identical inputs (the generic suite checks each
//! backend against f64 references; this checks that the two agree with each other): integer ops
//! bitwise, order-matched float ops to a few ulp, and a short chain of SAC-like steps (forward,
//! losses, backward, Adam, Polyak) recorded without any sync in between, compared after it.
//! Also the simple kernels (naive dense, sequential reductions) against the fused/tiled ones.
//! Skips with "SKIP: no wgpu adapter" when there is none.

use asac_gpu::backend::testsuite::TestRng;
use asac_gpu::backend::wgpu::{WgpuBackend, WgpuOptions};
use asac_gpu::backend::{AdamStep, Backend, CpuBackend, MlpLayout, buffer_from, draws};
use asac_gpu::rng::streams;

/// Largest |x − y| / max(|x|, |y|, floor).
fn max_rel(a: &[f32], b: &[f32], floor: f32) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(floor)).fold(0.0, f32::max)
}

/// Largest |x − y| and where.
fn max_abs(a: &[f32], b: &[f32]) -> (f32, usize) {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).enumerate().fold((0.0, 0), |m, (i, e)| if e > m.0 { (e, i) } else { m })
}

fn gpu(opts: WgpuOptions) -> Option<WgpuBackend> {
    WgpuBackend::for_tests(opts)
}

/// Tanh-Gaussian sample + backward: returns a ++ logp ++ d_head.
fn policy_head<B: Backend>(b: &B, rows: usize, na: usize, seed: u64) -> Vec<f32> {
    let mut rng = TestRng::new(seed);
    let mut head = rng.vec(rows * 2 * na, -1.5, 1.5);
    for r in 0..rows {
        head[r * 2 * na + na] = -23.0; // a clamped log σ in every row
    }
    let mut eps = b.alloc(rows * na);
    b.fill_normal(seed, streams::UPDATE_NOISE, 3, 0, rows * na, &mut eps);
    let hb = buffer_from(b, &head);
    let (mut a, mut lp) = (b.alloc(rows * na), b.alloc(rows));
    b.tanh_gaussian_sample(rows, na, &hb, &eps, &mut a, &mut lp);
    let ga = buffer_from(b, &rng.vec(rows * na, -1.0, 1.0));
    let gl = buffer_from(b, &rng.vec(rows, -1.0, 1.0));
    let mut dh = b.alloc(rows * 2 * na);
    b.tanh_gaussian_backward(rows, na, &hb, &eps, &a, &ga, &gl, &mut dh);
    let mut out = b.download(&a);
    out.extend(b.download(&lp));
    out.extend(b.download(&dh));
    out
}

#[test]
fn policy_head_matches_cpu() {
    let Some(g) = gpu(WgpuOptions::default()) else {
        return;
    };
    let c = CpuBackend::new();
    for &(rows, na) in &[(1usize, 1usize), (5, 3), (64, 6), (256, 17)] {
        let (x, y) = (policy_head(&g, rows, na, 7), policy_head(&c, rows, na, 7));
        let e = max_rel(&x, &y, 1.0);
        let (ea, at) = max_abs(&x, &y);
        let worst = (0..x.len()).max_by(|&i, &j| {
            let r = |k: usize| (x[k] - y[k]).abs() / x[k].abs().max(y[k].abs()).max(1e-3);
            r(i).total_cmp(&r(j))
        });
        if let Some(w) = worst {
            println!("  worst relative at {w}: {} vs {}", x[w], y[w]);
        }
        println!(
            "policy head rows {rows} A {na}: max rel diff {e:e}, max abs {ea:e} at {at} of {} ({} vs {})",
            x.len(),
            x[at],
            y[at]
        );
        assert!(e < 1e-5, "rows {rows} A {na}: {e}");
    }
}

/// A few SAC-v1-like updates of a V and a Q network, all recorded back to back.
fn mini_training<B: Backend>(b: &B, steps: u32) -> Vec<Vec<f32>> {
    let (obs, act, hid, batch, cap) = (5usize, 2usize, 32usize, 48usize, 300usize);
    let vnet = MlpLayout::with_hidden(obs, &[hid, hid], 1);
    let qnet = MlpLayout::with_hidden(obs + act, &[hid, hid], 1);
    let mut rng = TestRng::new(5);
    let replay_s = buffer_from(b, &rng.vec(cap * obs, -1.0, 1.0));
    let replay_a = buffer_from(b, &rng.vec(cap * act, -1.0, 1.0));
    let replay_r = buffer_from(b, &rng.vec(cap, -1.0, 1.0));
    let replay_d = buffer_from(b, &(0..cap).map(|i| (i % 7 == 0) as u32 as f32).collect::<Vec<_>>());
    let mut v = buffer_from(b, &vnet.init_params(1, draws::NET_V));
    let mut vt = buffer_from(b, &vnet.init_params(1, draws::NET_V));
    let mut q = buffer_from(b, &qnet.init_params(1, draws::NET_Q1));
    let (mut vm, mut vv, mut qm, mut qv) =
        (b.alloc(vnet.n_params()), b.alloc(vnet.n_params()), b.alloc(qnet.n_params()), b.alloc(qnet.n_params()));
    let (mut vg, mut qg) = (b.alloc(vnet.n_params()), b.alloc(qnet.n_params()));
    let mut idx = b.alloc_idx(batch);
    let (mut s, mut sa, mut r, mut d) =
        (b.alloc(batch * obs), b.alloc(batch * (obs + act)), b.alloc(batch), b.alloc(batch));
    let mut y = b.alloc(batch);
    let mut metrics = b.alloc(4);
    let mut hq: Vec<_> = (0..3).map(|_| b.alloc(batch * hid)).collect();
    let mut dq = b.alloc(batch);
    let (mut d1, mut d2) = (b.alloc(batch * hid), b.alloc(batch * hid));
    for t in 0..steps {
        b.sample_indices(9, t, cap as u32, batch, &mut idx);
        b.gather_rows(&replay_s, obs, &idx, batch, &mut s, obs, 0);
        b.gather_rows(&replay_s, obs, &idx, batch, &mut sa, obs + act, 0);
        b.gather_rows(&replay_a, act, &idx, batch, &mut sa, obs + act, obs);
        b.gather_rows(&replay_r, 1, &idx, batch, &mut r, 1, 0);
        b.gather_rows(&replay_d, 1, &idx, batch, &mut d, 1, 0);
        // y = r + γ(1 − d)·V̄(s) (s as a stand-in for s'), K = 2 (target and online).
        b.averaged_value_target(&vnet, &[(&vt, 0), (&v, 0)], &s, &r, &d, 0.99, batch, &mut y);
        // Q forward on (s, a), ½MSE to y, backward through the three layers.
        let (l0, l1, l2) = (qnet.layer(0), qnet.layer(1), qnet.layer(2));
        let [h0, h1, out] = &mut hq[..] else { unreachable!() };
        b.linear_forward(l0, &q, &sa, batch, qnet.act(0), h0);
        b.linear_forward(l1, &q, h0, batch, qnet.act(1), h1);
        b.linear_forward(l2, &q, h1, batch, qnet.act(2), out);
        b.half_mse_grad(batch, out, &y, &mut dq, &mut metrics, 1);
        b.linear_backward_params(l2, h1, &dq, batch, &mut qg);
        b.linear_backward_data(l2, &q, &dq, batch, Some(h1), &mut d1);
        b.linear_backward_params(l1, h0, &d1, batch, &mut qg);
        b.linear_backward_data(l1, &q, &d1, batch, Some(h0), &mut d2);
        b.linear_backward_params(l0, &sa, &d2, batch, &mut qg);
        b.adam(&mut q, &qg, &mut qm, &mut qv, AdamStep::new(3e-3, 0.9, 0.999, 1e-8, t as u64 + 1));
        // V regression onto min(Q, Q) − α·0 = Q(s, a) (detached): forward, MSE, backward, Adam.
        let (v0, v1, v2) = (vnet.layer(0), vnet.layer(1), vnet.layer(2));
        let mut a0 = b.alloc(batch * hid);
        let mut a1 = b.alloc(batch * hid);
        let mut vo = b.alloc(batch);
        b.linear_forward(v0, &v, &s, batch, vnet.act(0), &mut a0);
        b.linear_forward(v1, &v, &a0, batch, vnet.act(1), &mut a1);
        b.linear_forward(v2, &v, &a1, batch, vnet.act(2), &mut vo);
        let mut dv = b.alloc(batch);
        b.half_mse_grad(batch, &vo, &hq[2], &mut dv, &mut metrics, 2);
        b.linear_backward_params(v2, &a1, &dv, batch, &mut vg);
        let mut e1 = b.alloc(batch * hid);
        b.linear_backward_data(v2, &v, &dv, batch, Some(&a1), &mut e1);
        b.linear_backward_params(v1, &a0, &e1, batch, &mut vg);
        let mut e0 = b.alloc(batch * hid);
        b.linear_backward_data(v1, &v, &e1, batch, Some(&a0), &mut e0);
        b.linear_backward_params(v0, &s, &e0, batch, &mut vg);
        b.adam(&mut v, &vg, &mut vm, &mut vv, AdamStep::new(3e-3, 0.9, 0.999, 1e-8, t as u64 + 1));
        b.polyak(&mut vt, &v, 0.05);
        b.flush();
    }
    vec![
        b.download_idx(&idx).iter().map(|&i| i as f32).collect(),
        b.download(&q),
        b.download(&v),
        b.download(&vt),
        b.download(&metrics),
        b.download(&qg),
        b.download(&vg),
        b.download(&y),
    ]
}

/// Adam's first steps move a parameter by ≈ lr·g/(|g| + ε) whatever |g|, so a gradient that is
/// ~0 (a dead unit's bias) turns float32 rounding noise into a visible parameter difference; the
/// parameters are therefore compared in units of lr, the gradients relative to their largest entry.
#[test]
fn short_training_chain_matches_cpu() {
    let Some(g) = gpu(WgpuOptions::default()) else {
        return;
    };
    let c = CpuBackend::new();
    let lr = 3e-3f32;
    for steps in [1u32, 5] {
        let (x, y) = (mini_training(&g, steps), mini_training(&c, steps));
        assert_eq!(x[0], y[0], "minibatch indices must be bit-identical");
        for (name, i) in
            [("Q params", 1), ("V params", 2), ("V target", 3), ("losses", 4), ("Q grads", 5), ("V grads", 6), ("y", 7)]
        {
            let (ea, at) = max_abs(&x[i], &y[i]);
            let scale = y[i].iter().fold(0.0f32, |m, v| m.max(v.abs()));
            println!(
                "after {steps} steps, {name}: max abs diff {ea:e} at {at} ({} vs {}), largest |value| {scale:e}",
                x[i][at], y[i][at]
            );
            let tol = match i {
                1..=3 => 0.1 * lr * steps as f32,
                _ if steps == 1 => 1e-5 * scale.max(1e-2),
                // Later steps see the parameters' drift (up to 0.1·lr per step, above) through the
                // whole network: on an H100 the Q gradient of the parameter that had drifted most
                // (0.055·lr) differed by 1.4e-3 of the largest gradient after 5 steps.
                _ => 5e-3 * scale.max(1e-2),
            };
            assert!(ea <= tol, "{name} after {steps} steps: {ea} > {tol}");
        }
    }
}

#[test]
fn simple_kernels_agree_with_fused() {
    let Some(fused) = gpu(WgpuOptions::default()) else {
        return;
    };
    let simple = gpu(WgpuOptions::simple()).unwrap();
    let steps = 3;
    let (x, y) = (mini_training(&fused, steps), mini_training(&simple, steps));
    assert_eq!(x[0], y[0]);
    // Dense: naive and tiled sum k in the same order (bitwise) but for the default's thin
    // backward products, which sum in ranges (`KGroups::Thin`; `simple` keeps k order); the tree
    // reductions (losses) differ in order too, and through them the gradients.
    for (name, i) in [("Q params", 1), ("V params", 2), ("V target", 3), ("losses", 4)] {
        let e = max_rel(&x[i], &y[i], 1e-2);
        println!("simple vs fused after {steps} steps, {name}: max rel diff {e:e}");
        assert!(e < 1e-4, "{name}: {e}");
    }
}

/// The sequential reductions sum in the CPU's order, so they are bitwise the CPU's wherever the
/// driver evaluates `a·b + c` as two rounded operations (lavapipe does); a hardware driver may
/// contract it into one fused multiply-add (WGSL allows it: on an H100 the half-MSE of 256
/// elements differed in the last bit), so there the bound is a few ulp.
#[test]
fn sequential_reductions_are_bitwise_cpu() {
    let Some(g) = gpu(WgpuOptions::simple()) else {
        return;
    };
    let software = g.name().contains("Cpu");
    let c = CpuBackend::new();
    let mut rng = TestRng::new(3);
    for n in [1usize, 17, 256, 1000] {
        let x = rng.vec(n, -3.0, 3.0);
        let t = rng.vec(n, -3.0, 3.0);
        let (mg, mc) = (mean_mse(&g, &x, &t), mean_mse(&c, &x, &t));
        if software {
            assert_eq!(mg, mc, "n {n}: mean / half-MSE with sequential reduction must be bitwise the CPU's");
        } else {
            let e = max_rel(&mg, &mc, 1e-6);
            assert!(e <= 4.0 * f32::EPSILON, "n {n}: mean / half-MSE differ from the CPU's by {e:e} relative");
        }
    }
}

fn mean_mse<B: Backend>(b: &B, x: &[f32], t: &[f32]) -> Vec<f32> {
    let n = x.len();
    let (xb, tb) = (buffer_from(b, x), buffer_from(b, t));
    let mut met = b.alloc(2);
    let mut grad = b.alloc(n);
    b.mean(n, &xb, &mut met, 0);
    b.half_mse_grad(n, &xb, &tb, &mut grad, &mut met, 1);
    let mut out = b.download(&met);
    out.extend(b.download(&grad));
    out
}
