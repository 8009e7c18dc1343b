//! The backend test suite, written once and generic over [`Backend`]: every op against a float64
//! reference (forward ops) or float64 central finite differences of a float64 re-implementation
//! of the op's forward (gradient ops), Adam against hand-computed values, the averaged targets
//! against explicit loops over the K parameter sets.
//!
//! Instantiate it for a backend with [`crate::backend_testsuite!`]:
//!
//! ```ignore
//! asac_gpu::backend_testsuite!(asac_gpu::backend::CpuBackend::new());
//! ```
//!
//! The expression is evaluated inside each generated `#[test]` function, so a backend without a
//! device can skip with `match Wgpu::new() { Some(b) => b, None => { eprintln!("skipped: …"); return } }`.
//!
//! All inputs come from fixed Philox seeds, so every run checks the same cases.

use super::{Act, AdamStep, Backend, DataGradPair, LOG_STD_MAX, LOG_STD_MIN, Layer, MlpLayout, buffer_from, draws};
use crate::rng::{Philox, streams};

/// Generates one `#[test]` per function of [`crate::backend::testsuite`] for the backend that
/// `$make` builds.
#[macro_export]
macro_rules! backend_testsuite {
    ($make:expr) => {
        $crate::backend_testsuite!(@each $make;
            buffers_and_elementwise, sample_indices, gather_rows, fill_normal,
            linear_forward, linear_backward_data, linear_backward_params,
            tanh_gaussian_sample, tanh_gaussian_backward,
            soft_value_target, half_mse_grad, policy_loss_grad, alpha_loss_grad,
            averaged_value_target, averaged_twin_q_target, critic_loss_after_averaged_target,
            soft_losses_after_critic_loss, policy_sample_after_forward, tanh_backward_after_action_gradient, policy_samples_back_to_back,
            temperature_loss_after_soft_losses, exp_after_adam, minibatch_after_adam, hidden_backward_after_head,
            paired_dense_ops, half_mse_grad_pair, mlp_forward_tapes, mlp_forwards_in_sequence,
            layer_backward_fused,
            adam_golden, adam_matches_reference, polyak, adam_many,
            sample_and_gather, sample_policy_into, means, value_loss_grad);
    };
    (@each $make:expr; $($name:ident),* $(,)?) => {
        $(
            #[test]
            fn $name() {
                #[allow(unused_variables, unreachable_code)]
                let b = $make;
                $crate::backend::testsuite::$name(&b);
            }
        )*
    };
}

// ----- helpers ---------------------------------------------------------------------------------

/// Deterministic random inputs for tests.
pub struct TestRng(Philox);

impl TestRng {
    pub fn new(seed: u64) -> Self {
        Self(Philox::new(seed, 0x7e57))
    }
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0.uniform_range(lo, hi)
    }
    /// An integer in `[lo, hi]`.
    pub fn int(&mut self, lo: usize, hi: usize) -> usize {
        lo + crate::rng::below((hi - lo + 1) as u32, self.0.next_u32()) as usize
    }
    pub fn vec(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f32> {
        (0..n).map(|_| self.uniform(lo, hi) as f32).collect()
    }
    pub fn normal_vec(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.0.normal_f64() as f32).collect()
    }
}

pub fn to64(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| v as f64).collect()
}

/// `|got − want| ≤ atol + rtol·|want|` elementwise, with a readable failure.
pub fn assert_close(what: &str, got: &[f32], want: &[f64], rtol: f64, atol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let err = (g as f64 - w).abs();
        assert!(
            err <= atol + rtol * w.abs() && g.is_finite() == w.is_finite(),
            "{what}[{i}]: got {g}, want {w} (err {err:.3e}, tol {:.3e})",
            atol + rtol * w.abs()
        );
    }
}

/// Gradient check: `got` against f64 finite differences `want`, tolerance relative to the
/// largest reference component.
pub fn assert_grad(what: &str, got: &[f32], want: &[f64]) {
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-3);
    assert_close(what, got, want, 1e-3, 2e-5 * scale);
}

/// Central finite differences of `f` at `x` in f64 (step `1e-5·max(1, |xᵢ|)`).
pub fn fd_grad(f: impl Fn(&[f64]) -> f64, x: &[f64]) -> Vec<f64> {
    let mut xp = x.to_vec();
    (0..x.len())
        .map(|i| {
            let h = 1e-5 * x[i].abs().max(1.0);
            xp[i] = x[i] + h;
            let fp = f(&xp);
            xp[i] = x[i] - h;
            let fm = f(&xp);
            xp[i] = x[i];
            (fp - fm) / (2.0 * h)
        })
        .collect()
}

fn dot64(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

// ----- float64 reference forwards ------------------------------------------------------------------

/// `act(x·Wᵀ + b)` in f64.
pub fn ref_linear(layer: Layer, p: &[f64], x: &[f64], rows: usize, act: Act) -> Vec<f64> {
    let (ni, no) = (layer.in_dim, layer.out_dim);
    let mut y = vec![0.0; rows * no];
    for r in 0..rows {
        for o in 0..no {
            let w = &p[layer.offset + o * ni..layer.offset + (o + 1) * ni];
            let z = dot64(&x[r * ni..(r + 1) * ni], w) + p[layer.bias_offset() + o];
            y[r * no + o] = match act {
                Act::Identity => z,
                Act::Relu => z.max(0.0),
            };
        }
    }
    y
}

/// A whole MLP in f64.
pub fn ref_mlp(net: &MlpLayout, p: &[f64], x: &[f64], rows: usize) -> Vec<f64> {
    let mut h = x.to_vec();
    for l in 0..net.n_layers() {
        h = ref_linear(net.layer(l), p, &h, rows, net.act(l));
    }
    h
}

pub fn softplus64(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// The tanh-Gaussian sample in f64: `(a, logp)`.
pub fn ref_tanh_gaussian(rows: usize, na: usize, head: &[f64], eps: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let mut a = vec![0.0; rows * na];
    let mut lp = vec![0.0; rows];
    let half_ln_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    for r in 0..rows {
        for j in 0..na {
            let mu = head[r * 2 * na + j];
            let ls = head[r * 2 * na + na + j].clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
            let e = eps[r * na + j];
            let u = mu + ls.exp() * e;
            a[r * na + j] = u.tanh();
            lp[r] += -0.5 * e * e - ls - half_ln_2pi - 2.0 * (std::f64::consts::LN_2 - u - softplus64(-2.0 * u));
        }
    }
    (a, lp)
}

// ----- the tests -------------------------------------------------------------------------------

/// alloc / upload / download / copy / copy_cols / add_assign / exp / min / mean.
pub fn buffers_and_elementwise<B: Backend>(b: &B) {
    let mut rng = TestRng::new(1);
    let mut x = b.alloc(10);
    assert_eq!(b.buf_len(&x), 10);
    assert_eq!(b.download(&x), vec![0.0; 10], "alloc must zero-fill");
    b.upload(&mut x, 3, &[1.0, 2.0, 3.0]);
    assert_eq!(b.download(&x), vec![0., 0., 0., 1., 2., 3., 0., 0., 0., 0.]);
    let idx = b.alloc_idx(5);
    assert_eq!(b.download_idx(&idx), vec![0; 5]);

    let src = buffer_from(b, &rng.vec(10, -1.0, 1.0));
    let mut dst = buffer_from(b, &[9.0; 12]);
    b.copy(&src, &mut dst);
    let got = b.download(&dst);
    assert_eq!(&got[..10], &b.download(&src)[..]);
    assert_eq!(&got[10..], &[9.0, 9.0], "copy must not write past the source length");

    // copy_cols: put a 3×2 block into columns 1..3 of a 3×4 matrix.
    let s = buffer_from(b, &[1., 2., 3., 4., 5., 6., 7., 8., 9.]); // 3×3
    let mut d = buffer_from(b, &[-1.0; 12]);
    b.copy_cols(3, 2, &s, 3, 1, &mut d, 4, 1);
    assert_eq!(b.download(&d), vec![-1., 2., 3., -1., -1., 5., 6., -1., -1., 8., 9., -1.]);

    let n = 37;
    let av = rng.vec(n, -3.0, 3.0);
    let bv = rng.vec(n, -3.0, 3.0);
    let (ab, bb) = (buffer_from(b, &av), buffer_from(b, &bv));
    let mut acc = buffer_from(b, &av);
    b.add_assign(n, &mut acc, &bb);
    let want: Vec<f64> = av.iter().zip(&bv).map(|(x, y)| *x as f64 + *y as f64).collect();
    assert_close("add_assign", &b.download(&acc), &want, 1e-7, 0.0);
    let mut e = b.alloc(n);
    b.exp(n, &ab, &mut e);
    let want: Vec<f64> = av.iter().map(|x| (*x as f64).exp()).collect();
    assert_close("exp", &b.download(&e), &want, 1e-6, 0.0);
    let mut mn = b.alloc(n);
    b.min(n, &ab, &bb, &mut mn);
    let want: Vec<f64> = av.iter().zip(&bv).map(|(x, y)| (*x as f64).min(*y as f64)).collect();
    assert_close("min", &b.download(&mn), &want, 0.0, 0.0);
    let mut met = b.alloc(4);
    b.mean(n, &ab, &mut met, 2);
    let want = av.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
    let got = b.download(&met);
    assert_close("mean", &got[2..3], &[want], 1e-5, 1e-6);
    assert_eq!([got[0], got[1], got[3]], [0.0; 3], "mean writes only its slot");
}

/// Minibatch indices follow `draws::minibatch_index` exactly and stay in range.
pub fn sample_indices<B: Backend>(b: &B) {
    for &(seed, step, bound, n) in &[(3u64, 0u32, 1u32, 5usize), (3, 7, 1000, 257), (11, 123_456, 1_000_000, 64)] {
        let mut idx = b.alloc_idx(n + 3);
        b.sample_indices(seed, step, bound, n, &mut idx);
        let got = b.download_idx(&idx);
        for (row, &i) in got[..n].iter().enumerate() {
            assert_eq!(i, draws::minibatch_index(seed, step, row as u32, bound), "row {row}");
            assert!(i < bound);
        }
        assert_eq!(&got[n..], &[0, 0, 0], "writes past n");
    }
    // Spread: 4096 draws over 8 bins.
    let mut idx = b.alloc_idx(4096);
    b.sample_indices(5, 1, 8, 4096, &mut idx);
    let mut bins = [0usize; 8];
    for i in b.download_idx(&idx) {
        bins[i as usize] += 1;
    }
    assert!(bins.iter().all(|&c| (400..=624).contains(&c)), "{bins:?}");
}

/// Row gather into a strided destination.
pub fn gather_rows<B: Backend>(b: &B) {
    let mut rng = TestRng::new(2);
    let (n, cols, rows) = (13, 3, 6);
    let srcv = rng.vec(n * cols, -1.0, 1.0);
    let src = buffer_from(b, &srcv);
    let mut idx = b.alloc_idx(rows);
    b.sample_indices(9, 4, n as u32, rows, &mut idx);
    let iv = b.download_idx(&idx);
    let (stride, off) = (5, 2);
    let mut dst = buffer_from(b, &vec![7.0; rows * stride]);
    b.gather_rows(&src, cols, &idx, rows, &mut dst, stride, off);
    let got = b.download(&dst);
    for r in 0..rows {
        for c in 0..stride {
            let want = if (off..off + cols).contains(&c) { srcv[iv[r] as usize * cols + c - off] } else { 7.0 };
            assert_eq!(got[r * stride + c], want, "({r}, {c})");
        }
    }
}

/// Gaussian noise follows `draws::normal`, with an element offset that is not a multiple of 4.
pub fn fill_normal<B: Backend>(b: &B) {
    for &(stream, step, off, n) in &[(streams::UPDATE_NOISE, 0u32, 0u32, 13usize), (streams::ACT_NOISE, 9, 5, 22)] {
        let mut x = b.alloc(n + 1);
        b.fill_normal(42, stream, step, off, n, &mut x);
        let got = b.download(&x);
        let want: Vec<f64> = (0..n).map(|i| draws::normal(42, stream, step, off + i as u32) as f64).collect();
        // ln/sqrt/cos/sin may differ by a few ulp on a GPU.
        assert_close("fill_normal", &got[..n], &want, 1e-5, 1e-6);
        assert_eq!(got[n], 0.0);
    }
    let n = 40_000;
    let mut x = b.alloc(n);
    b.fill_normal(1, streams::UPDATE_NOISE, 3, 0, n, &mut x);
    let v = to64(&b.download(&x));
    let mean = v.iter().sum::<f64>() / n as f64;
    let var = v.iter().map(|z| (z - mean) * (z - mean)).sum::<f64>() / n as f64;
    assert!(mean.abs() < 0.02 && (var - 1.0).abs() < 0.03, "mean {mean}, var {var}");
}

/// Random layer shapes, covering both the thin (`out ≤ 8`) and the GEMM paths of a CPU backend.
fn layer_cases(rng: &mut TestRng) -> Vec<(usize, MlpLayout)> {
    let mut cases = vec![];
    for t in 0..12 {
        let rows = rng.int(1, 9);
        let ni = rng.int(1, 40);
        let no = if t % 2 == 0 { rng.int(1, 8) } else { rng.int(9, 40) };
        let pre = rng.int(1, 5);
        // Two layers: the tested one is layer 1, so its flat offset is non-zero.
        cases.push((rows, MlpLayout::new(vec![pre, ni, no])));
    }
    cases
}

/// Dense forward against the f64 reference, both activations.
pub fn linear_forward<B: Backend>(b: &B) {
    let mut rng = TestRng::new(3);
    for (rows, net) in layer_cases(&mut rng) {
        let layer = net.layer(1);
        let p = rng.vec(net.n_params(), -1.0, 1.0);
        let x = rng.vec(rows * layer.in_dim, -2.0, 2.0);
        let (pb, xb) = (buffer_from(b, &p), buffer_from(b, &x));
        for act in [Act::Identity, Act::Relu] {
            let mut y = b.alloc(rows * layer.out_dim);
            b.linear_forward(layer, &pb, &xb, rows, act, &mut y);
            let want = ref_linear(layer, &to64(&p), &to64(&x), rows, act);
            let tol = 2e-6 * layer.in_dim as f64;
            assert_close(&format!("linear_forward {net:?} rows {rows} {act:?}"), &b.download(&y), &want, tol, tol);
        }
    }
}

/// Data gradient (with and without the fused ReLU mask) against FD of
/// `L(z) = Σ c ⊙ (act_in(z)·Wᵀ + b)`.
pub fn linear_backward_data<B: Backend>(b: &B) {
    let mut rng = TestRng::new(4);
    let mut cases: Vec<(usize, MlpLayout, bool)> =
        layer_cases(&mut rng).into_iter().map(|(r, n)| (r, n, false)).collect();
    cases.push((24, MlpLayout::new(vec![3, 17, 40]), true));
    cases.push((12, MlpLayout::new(vec![2, 9, 5]), true));
    for (rows, net, zero_rows) in cases {
        let layer = net.layer(1);
        let p = rng.vec(net.n_params(), -1.0, 1.0);
        let z = rng.vec(rows * layer.in_dim, -2.0, 2.0);
        let mut c = rng.vec(rows * layer.out_dim, -1.0, 1.0);
        if zero_rows {
            // Upstream rows that are exactly zero (as when min(Q₁, Q₂) routes a row's gradient
            // to the other network): their input gradient must be exactly zero.
            for r in (0..rows).filter(|r| r % 3 != 0) {
                c[r * layer.out_dim..(r + 1) * layer.out_dim].fill(0.0);
            }
        }
        let p64 = to64(&p);
        let c64 = to64(&c);
        for relu in [false, true] {
            let x: Vec<f32> = if relu { z.iter().map(|v| v.max(0.0)).collect() } else { z.clone() };
            let (pb, cb, xb) = (buffer_from(b, &p), buffer_from(b, &c), buffer_from(b, &x));
            let mut dx = b.alloc(rows * layer.in_dim);
            b.linear_backward_data(layer, &pb, &cb, rows, relu.then_some(&xb), &mut dx);
            let want = fd_grad(
                |z| {
                    let x: Vec<f64> = if relu { z.iter().map(|v| v.max(0.0)).collect() } else { z.to_vec() };
                    dot64(&c64, &ref_linear(layer, &p64, &x, rows, Act::Identity))
                },
                &to64(&z),
            );
            let got = b.download(&dx);
            assert_grad(&format!("linear_backward_data {net:?} relu {relu} zero rows {zero_rows}"), &got, &want);
            if zero_rows {
                for r in (0..rows).filter(|r| r % 3 != 0) {
                    assert!(got[r * layer.in_dim..(r + 1) * layer.in_dim].iter().all(|&v| v == 0.0), "row {r}");
                }
            }
        }
    }
}

/// Weight/bias gradient against FD over the parameters; other layers' slots untouched.
pub fn linear_backward_params<B: Backend>(b: &B) {
    let mut rng = TestRng::new(5);
    for (rows, net) in layer_cases(&mut rng) {
        let layer = net.layer(1);
        let p = rng.vec(net.n_params(), -1.0, 1.0);
        let x = rng.vec(rows * layer.in_dim, -2.0, 2.0);
        let c = rng.vec(rows * layer.out_dim, -1.0, 1.0);
        let (xb, cb) = (buffer_from(b, &x), buffer_from(b, &c));
        let mut g = buffer_from(b, &vec![123.0; net.n_params()]);
        b.linear_backward_params(layer, &xb, &cb, rows, &mut g);
        let got = b.download(&g);
        let (x64, c64) = (to64(&x), to64(&c));
        let range = layer.offset..layer.offset + layer.n_params();
        let want = fd_grad(
            |q| {
                let mut p64 = to64(&p);
                p64[range.clone()].copy_from_slice(q);
                dot64(&c64, &ref_linear(layer, &p64, &x64, rows, Act::Identity))
            },
            &to64(&p[range.clone()]),
        );
        assert_grad(&format!("linear_backward_params {net:?} rows {rows}"), &got[range.clone()], &want);
        assert!(got[..layer.offset].iter().all(|&v| v == 123.0), "wrote outside its layer");
    }
}

/// Heads covering the clamp region (raw log σ below −20 and above 2) and saturated tanh.
fn policy_head(rng: &mut TestRng, rows: usize, na: usize, saturate: bool) -> Vec<f32> {
    let mut h = vec![0.0f32; rows * 2 * na];
    for r in 0..rows {
        for j in 0..na {
            h[r * 2 * na + j] = rng.uniform(-1.5, 1.5) as f32 * if saturate && j == 0 { 10.0 } else { 1.0 };
            h[r * 2 * na + na + j] = match (r + j) % 5 {
                0 => -23.0,
                1 => 2.7,
                _ => rng.uniform(-3.0, 1.5) as f32,
            };
        }
    }
    h
}

/// Tanh-Gaussian sample: actions and log-probs against the f64 reference.
pub fn tanh_gaussian_sample<B: Backend>(b: &B) {
    let mut rng = TestRng::new(6);
    for &(rows, na) in &[(1usize, 1usize), (7, 3), (16, 6)] {
        let head = policy_head(&mut rng, rows, na, true);
        let eps = rng.normal_vec(rows * na);
        let (hb, eb) = (buffer_from(b, &head), buffer_from(b, &eps));
        let (mut a, mut lp) = (b.alloc(rows * na), b.alloc(rows));
        b.tanh_gaussian_sample(rows, na, &hb, &eb, &mut a, &mut lp);
        let (wa, wl) = ref_tanh_gaussian(rows, na, &to64(&head), &to64(&eps));
        assert_close("tanh_gaussian a", &b.download(&a), &wa, 1e-5, 1e-6);
        let lscale = wl.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        assert_close("tanh_gaussian logp", &b.download(&lp), &wl, 1e-5, 1e-5 * lscale);
    }
}

/// Tanh-Gaussian backward against FD of `L(head) = Σ c_a ⊙ a + Σ c_l ⊙ logp` (ε fixed).
pub fn tanh_gaussian_backward<B: Backend>(b: &B) {
    let mut rng = TestRng::new(7);
    for &(rows, na) in &[(1usize, 1usize), (5, 3), (9, 6)] {
        let head = policy_head(&mut rng, rows, na, false);
        let eps = rng.normal_vec(rows * na);
        let ca = rng.vec(rows * na, -1.0, 1.0);
        let cl = rng.vec(rows, -1.0, 1.0);
        let (hb, eb) = (buffer_from(b, &head), buffer_from(b, &eps));
        let (mut a, mut lp) = (b.alloc(rows * na), b.alloc(rows));
        b.tanh_gaussian_sample(rows, na, &hb, &eb, &mut a, &mut lp);
        let (cab, clb) = (buffer_from(b, &ca), buffer_from(b, &cl));
        let mut dh = b.alloc(rows * 2 * na);
        b.tanh_gaussian_backward(rows, na, &hb, &eb, &a, &cab, &clb, &mut dh);
        let (eps64, ca64, cl64) = (to64(&eps), to64(&ca), to64(&cl));
        let want = fd_grad(
            |h| {
                let (a, lp) = ref_tanh_gaussian(rows, na, h, &eps64);
                dot64(&ca64, &a) + dot64(&cl64, &lp)
            },
            &to64(&head),
        );
        let got = b.download(&dh);
        assert_grad(&format!("tanh_gaussian_backward rows {rows} A {na}"), &got, &want);
        for r in 0..rows {
            for j in 0..na {
                let raw = head[r * 2 * na + na + j];
                if !(LOG_STD_MIN..=LOG_STD_MAX).contains(&raw) {
                    assert_eq!(got[r * 2 * na + na + j], 0.0, "clamped log σ must get no gradient");
                }
            }
        }
    }
}

/// `min(q1, q2) − α·logp`.
pub fn soft_value_target<B: Backend>(b: &B) {
    let mut rng = TestRng::new(8);
    let n = 19;
    let (q1, q2, lp) = (rng.vec(n, -5.0, 5.0), rng.vec(n, -5.0, 5.0), rng.vec(n, -8.0, 3.0));
    let alpha = 0.37f32;
    let mut out = b.alloc(n);
    b.soft_value_target(
        n,
        &buffer_from(b, &q1),
        &buffer_from(b, &q2),
        &buffer_from(b, &lp),
        &buffer_from(b, &[alpha]),
        &mut out,
    );
    let want: Vec<f64> = (0..n).map(|i| (q1[i] as f64).min(q2[i] as f64) - alpha as f64 * lp[i] as f64).collect();
    assert_close("soft_value_target", &b.download(&out), &want, 1e-6, 1e-6);
}

/// `½·mean((p − t)²)`: value against f64, gradient against FD.
pub fn half_mse_grad<B: Backend>(b: &B) {
    let mut rng = TestRng::new(9);
    for n in [1usize, 7, 256] {
        let (p, t) = (rng.vec(n, -3.0, 3.0), rng.vec(n, -3.0, 3.0));
        let t64 = to64(&t);
        let f = |p: &[f64]| 0.5 * p.iter().zip(&t64).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / n as f64;
        let mut g = b.alloc(n);
        let mut met = b.alloc(3);
        b.half_mse_grad(n, &buffer_from(b, &p), &buffer_from(b, &t), &mut g, &mut met, 1);
        assert_close("half_mse value", &b.download(&met)[1..2], &[f(&to64(&p))], 1e-5, 1e-7);
        assert_grad("half_mse grad", &b.download(&g), &fd_grad(f, &to64(&p)));
    }
}

/// `mean(α·logp − min(q1, q2))`: value against f64, all three gradients against FD.
pub fn policy_loss_grad<B: Backend>(b: &B) {
    let mut rng = TestRng::new(10);
    for n in [1usize, 9, 64] {
        let (q1, q2, lp) = (rng.vec(n, -5.0, 5.0), rng.vec(n, -5.0, 5.0), rng.vec(n, -8.0, 3.0));
        let alpha = 0.2f32;
        let a64 = alpha as f64;
        let f =
            |q1: &[f64], q2: &[f64], lp: &[f64]| (0..n).map(|i| a64 * lp[i] - q1[i].min(q2[i])).sum::<f64>() / n as f64;
        let (q1d, q2d, lpd) = (to64(&q1), to64(&q2), to64(&lp));
        let (mut g1, mut g2, mut gl, mut met) = (b.alloc(n), b.alloc(n), b.alloc(n), b.alloc(2));
        b.policy_loss_grad(
            n,
            &buffer_from(b, &q1),
            &buffer_from(b, &q2),
            &buffer_from(b, &lp),
            &buffer_from(b, &[alpha]),
            &mut g1,
            &mut g2,
            &mut gl,
            &mut met,
            0,
        );
        assert_close("policy loss", &b.download(&met)[..1], &[f(&q1d, &q2d, &lpd)], 1e-5, 1e-6);
        assert_grad("policy dq1", &b.download(&g1), &fd_grad(|x| f(x, &q2d, &lpd), &q1d));
        assert_grad("policy dq2", &b.download(&g2), &fd_grad(|x| f(&q1d, x, &lpd), &q2d));
        assert_grad("policy dlogp", &b.download(&gl), &fd_grad(|x| f(&q1d, &q2d, x), &lpd));
    }
}

/// `J(α) = mean(−α(logp + H̄))` and its gradient w.r.t. `log α` (FD over `log α`).
pub fn alpha_loss_grad<B: Backend>(b: &B) {
    let mut rng = TestRng::new(11);
    for &(n, log_alpha, h) in &[(1usize, 0.0f64, -1.0f32), (33, -1.7, -3.0), (256, 0.4, -6.0)] {
        let lp = rng.vec(n, -6.0, 2.0);
        let lp64 = to64(&lp);
        let f = |la: &[f64]| -la[0].exp() * lp64.iter().map(|l| l + h as f64).sum::<f64>() / n as f64;
        let alpha = (log_alpha.exp()) as f32;
        let (mut g, mut met) = (b.alloc(1), b.alloc(3));
        b.alpha_loss_grad(n, &buffer_from(b, &lp), &buffer_from(b, &[alpha]), h, &mut g, &mut met, 2);
        let la = [(alpha as f64).ln()];
        assert_close("alpha loss", &b.download(&met)[2..3], &[f(&la)], 1e-5, 1e-6);
        assert_grad("alpha grad", &b.download(&g), &fd_grad(f, &la));
    }
}

/// Runs an MLP forward on the backend with `linear_forward` calls.
pub fn backend_mlp<B: Backend>(b: &B, net: &MlpLayout, p: &B::Buf, x: &B::Buf, rows: usize) -> Vec<f32> {
    let mut h = b.alloc(rows * net.in_dim());
    b.copy_cols(rows, net.in_dim(), x, net.in_dim(), 0, &mut h, net.in_dim(), 0);
    for l in 0..net.n_layers() {
        let layer = net.layer(l);
        let mut y = b.alloc(rows * layer.out_dim);
        b.linear_forward(layer, p, &h, rows, net.act(l), &mut y);
        h = y;
    }
    b.download(&h)
}

/// The averaged V target against an explicit loop over the K parameter sets (f64), and for
/// K = 1 bitwise against `r + (γ(1−d))·V(s')` from `linear_forward`.
pub fn averaged_value_target<B: Backend>(b: &B) {
    let mut rng = TestRng::new(12);
    for &(k, rows, obs, hid) in
        &[(1usize, 5usize, 3usize, 16usize), (2, 8, 11, 24), (5, 33, 4, 12), (10, 4, 11, 32), (3, 70, 9, 64)]
    {
        let net = MlpLayout::with_hidden(obs, &[hid, hid], 1);
        let sets: Vec<Vec<f32>> = (0..k).map(|i| net.init_params(100 + i as u64, draws::NET_V)).collect();
        let s2 = rng.vec(rows * obs, -2.0, 2.0);
        let r = rng.vec(rows, -1.0, 1.0);
        let d: Vec<f32> = (0..rows).map(|i| (i % 3 == 0) as u32 as f32).collect();
        let gamma = 0.99f32;
        let bufs: Vec<B::Buf> = sets.iter().map(|p| buffer_from(b, p)).collect();
        let refs: Vec<(&B::Buf, usize)> = bufs.iter().map(|p| (p, 0)).collect();
        let (s2b, rb, db) = (buffer_from(b, &s2), buffer_from(b, &r), buffer_from(b, &d));
        let mut y = b.alloc(rows);
        b.averaged_value_target(&net, &refs, &s2b, &rb, &db, gamma, rows, &mut y);
        let got = b.download(&y);
        // The same sets laid out as the snapshot ring keeps them: set 0 alone, sets 1.. inside
        // one contiguous buffer (after a gap, in a rotated slot order) — bitwise the same.
        let np = net.n_params();
        let slot_of = |i: usize| (i + 1) % k.max(2); // set i ≥ 1 lives in slot slot_of(i)
        let mut stack = vec![-7.0f32; 3 + k.max(2) * np];
        for (i, p) in sets.iter().enumerate().skip(1) {
            stack[3 + slot_of(i) * np..3 + (slot_of(i) + 1) * np].copy_from_slice(p);
        }
        let stack_b = buffer_from(b, &stack);
        let mut stacked: Vec<(&B::Buf, usize)> = vec![(&bufs[0], 0)];
        stacked.extend((1..k).map(|i| (&stack_b, 3 + slot_of(i) * np)));
        let mut y2 = b.alloc(rows);
        b.averaged_value_target(&net, &stacked, &s2b, &rb, &db, gamma, rows, &mut y2);
        assert_eq!(b.download(&y2), got, "averaged_value_target K={k}: sets at offsets in one buffer");

        // Explicit loop over the K sets in f64.
        let mut want = vec![0.0f64; rows];
        let mut vsum = vec![0.0f64; rows];
        for p in &sets {
            let v = ref_mlp(&net, &to64(p), &to64(&s2), rows);
            for i in 0..rows {
                vsum[i] += v[i];
            }
        }
        for i in 0..rows {
            want[i] = r[i] as f64 + gamma as f64 * (1.0 - d[i] as f64) * vsum[i] / k as f64;
        }
        assert_close(&format!("averaged_value_target K={k}"), &got, &want, 1e-5, 1e-5);

        if k == 1 {
            let v = backend_mlp(b, &net, &bufs[0], &s2b, rows);
            let plain: Vec<f32> = (0..rows).map(|i| r[i] + (gamma * (1.0 - d[i])) * v[i]).collect();
            assert_eq!(got, plain, "K = 1 must be bitwise the plain SAC target");
        }
    }
}

/// The averaged twin-Q (SAC-v2) target against an explicit loop over the K twin sets (f64).
pub fn averaged_twin_q_target<B: Backend>(b: &B) {
    let mut rng = TestRng::new(13);
    for &(k, rows, inp, hid) in &[(1usize, 6usize, 5usize, 16usize), (3, 9, 14, 20), (7, 17, 4, 9), (2, 40, 14, 64)] {
        let net = MlpLayout::with_hidden(inp, &[hid, hid], 1);
        let sets: Vec<(Vec<f32>, Vec<f32>)> = (0..k)
            .map(|i| (net.init_params(200 + i as u64, draws::NET_Q1), net.init_params(200 + i as u64, draws::NET_Q2)))
            .collect();
        let x = rng.vec(rows * inp, -2.0, 2.0);
        let lp = rng.vec(rows, -4.0, 2.0);
        let r = rng.vec(rows, -1.0, 1.0);
        let d: Vec<f32> = (0..rows).map(|i| (i % 4 == 1) as u32 as f32).collect();
        let (gamma, alpha) = (0.9f32, 0.3f32);
        let bufs: Vec<(B::Buf, B::Buf)> = sets.iter().map(|(a, c)| (buffer_from(b, a), buffer_from(b, c))).collect();
        let refs: Vec<[(&B::Buf, usize); 2]> = bufs.iter().map(|(a, c)| [(a, 0), (c, 0)]).collect();
        let (xb, lpb, ab, rb, db) =
            (buffer_from(b, &x), buffer_from(b, &lp), buffer_from(b, &[alpha]), buffer_from(b, &r), buffer_from(b, &d));
        let mut y = b.alloc(rows);
        b.averaged_twin_q_target(&net, &refs, &xb, &lpb, &ab, &rb, &db, gamma, rows, &mut y);
        // As the ring keeps them: set 0 in its own two buffers, sets 1.. in two stacks (one per
        // twin member), newest slot first — bitwise the same.
        let np = net.n_params();
        let mut stacks = [vec![0.5f32; k * np], vec![0.25f32; k * np]];
        for (i, (p1, p2)) in sets.iter().enumerate().skip(1) {
            let slot = k - i;
            stacks[0][slot * np..(slot + 1) * np].copy_from_slice(p1);
            stacks[1][slot * np..(slot + 1) * np].copy_from_slice(p2);
        }
        let (s0, s1) = (buffer_from(b, &stacks[0]), buffer_from(b, &stacks[1]));
        let mut stacked: Vec<[(&B::Buf, usize); 2]> = vec![refs[0]];
        stacked.extend((1..k).map(|i| [(&s0, (k - i) * np), (&s1, (k - i) * np)]));
        let mut y2 = b.alloc(rows);
        b.averaged_twin_q_target(&net, &stacked, &xb, &lpb, &ab, &rb, &db, gamma, rows, &mut y2);
        assert_eq!(b.download(&y2), b.download(&y), "averaged_twin_q_target K={k}: sets at offsets");
        let mut qsum = vec![0.0f64; rows];
        for (p1, p2) in &sets {
            let q1 = ref_mlp(&net, &to64(p1), &to64(&x), rows);
            let q2 = ref_mlp(&net, &to64(p2), &to64(&x), rows);
            for i in 0..rows {
                qsum[i] += q1[i].min(q2[i]);
            }
        }
        let want: Vec<f64> = (0..rows)
            .map(|i| {
                r[i] as f64 + gamma as f64 * (1.0 - d[i] as f64) * (qsum[i] / k as f64 - alpha as f64 * lp[i] as f64)
            })
            .collect();
        assert_close(&format!("averaged_twin_q_target K={k}"), &b.download(&y), &want, 1e-5, 1e-5);
    }
}

/// The paired (ensemble-of-two) dense ops are bitwise two single ops, for every layout a critic
/// needs (shared and separate inputs, masked and unmasked data gradients, the summed column
/// window of the input gradient), on shapes that are and are not multiples of GPU tiles.
pub fn paired_dense_ops<B: Backend>(b: &B) {
    let mut rng = TestRng::new(21);
    for &(rows, inp, hid) in &[(5usize, 7usize, 16usize), (70, 14, 64), (33, 9, 40)] {
        let net = MlpLayout::with_hidden(inp, &[hid, hid], 1);
        let p: Vec<B::Buf> = (0..2).map(|m| buffer_from(b, &net.init_params(50 + m, draws::NET_Q1))).collect();
        let x = buffer_from(b, &rng.vec(rows * inp, -1.5, 1.5));
        let x2 = buffer_from(b, &rng.vec(rows * inp, -1.5, 1.5));
        for l in 0..net.n_layers() {
            let layer = net.layer(l);
            let (ni, no) = (layer.in_dim, layer.out_dim);
            let xin: [B::Buf; 2] = [0, 1].map(|_| buffer_from(b, &rng.vec(rows * ni, -1.0, 1.0)));
            let xs = if l == 0 { [&x, &x2] } else { [&xin[0], &xin[1]] };
            for shared in [true, false] {
                let xm = if shared { [xs[0], xs[0]] } else { xs };
                let (mut y0, mut y1) = (b.alloc(rows * no), b.alloc(rows * no));
                b.linear_forward_pair(layer, [&p[0], &p[1]], xm, rows, net.act(l), [&mut y0, &mut y1]);
                for (m, y) in [(0, &y0), (1, &y1)] {
                    let mut want = b.alloc(rows * no);
                    b.linear_forward(layer, &p[m], xm[m], rows, net.act(l), &mut want);
                    assert_eq!(b.download(y), b.download(&want), "forward pair member {m} layer {l} rows {rows}");
                }
            }
            let dy: [B::Buf; 2] = [0, 1].map(|_| buffer_from(b, &rng.vec(rows * no, -1.0, 1.0)));
            for masked in [false, true] {
                let (mut d0, mut d1) = (b.alloc(rows * ni), b.alloc(rows * ni));
                let relu = masked.then_some([xs[0], xs[1]]);
                b.linear_backward_data_pair(layer, [&p[0], &p[1]], [&dy[0], &dy[1]], rows, relu, [&mut d0, &mut d1]);
                for (m, d) in [(0, &d0), (1, &d1)] {
                    let mut want = b.alloc(rows * ni);
                    b.linear_backward_data(layer, &p[m], &dy[m], rows, relu.map(|r| r[m]), &mut want);
                    assert_eq!(b.download(d), b.download(&want), "data pair member {m} layer {l} masked {masked}");
                }
            }
            let np = net.n_params();
            let (mut g0, mut g1) = (buffer_from(b, &vec![9.0; np]), buffer_from(b, &vec![9.0; np]));
            b.linear_backward_params_pair(layer, [xs[0], xs[1]], [&dy[0], &dy[1]], rows, [&mut g0, &mut g1]);
            for (m, g) in [(0, &g0), (1, &g1)] {
                let mut want = buffer_from(b, &vec![9.0; np]);
                b.linear_backward_params(layer, xs[m], &dy[m], rows, &mut want);
                assert_eq!(b.download(g), b.download(&want), "params pair member {m} layer {l}");
            }
            if l == 0 {
                // Σ of both input gradients over a column window (the action columns).
                for (off, cols) in [(0, ni), (ni - 3, 3), (2, 1)] {
                    let mut out = buffer_from(b, &vec![5.0; rows * cols + 2]);
                    b.linear_backward_data_pair_sum(layer, [&p[0], &p[1]], [&dy[0], &dy[1]], rows, off, cols, &mut out);
                    let (mut w0, mut w1) = (b.alloc(rows * ni), b.alloc(rows * ni));
                    b.linear_backward_data(layer, &p[0], &dy[0], rows, None, &mut w0);
                    b.linear_backward_data(layer, &p[1], &dy[1], rows, None, &mut w1);
                    let (w0, w1) = (b.download(&w0), b.download(&w1));
                    let mut want: Vec<f32> = (0..rows * cols)
                        .map(|e| w0[(e / cols) * ni + off + e % cols] + w1[(e / cols) * ni + off + e % cols])
                        .collect();
                    want.extend([5.0, 5.0]);
                    assert_eq!(b.download(&out), want, "pair sum rows {rows} cols {off}..{}", off + cols);
                }
            }
        }
    }
}

/// [`Backend::mlp_forward`] / [`Backend::mlp_forward_pair`] are bitwise the chain of
/// [`Backend::linear_forward`] calls, for value, critic and policy shapes (thin and wide heads,
/// one to four layers, partial row tiles; on the fused GPU kernel every column-group width: one,
/// two and four columns per thread, and full-width hidden layers, whose tiles skip the bounds
/// arithmetic).
pub fn mlp_forward_tapes<B: Backend>(b: &B) {
    let mut rng = TestRng::new(23);
    for (rows, sizes) in [
        (5usize, vec![3usize, 16, 16, 1]),
        (13, vec![5, 64, 64, 2]),
        (19, vec![6, 128, 128, 96, 3]),
        (70, vec![14, 64, 40, 1]),
        (33, vec![9, 24, 30, 12]),
        (20, vec![7, 40, 45]),
        (9, vec![5, 16, 8, 16, 6]),
        (17, vec![4, 6]),
        (40, vec![11, 256, 256, 1]),
        (21, vec![17, 200, 130, 12]),
    ] {
        let net = MlpLayout::new(sizes.clone());
        let x = buffer_from(b, &rng.vec(rows * net.in_dim(), -1.5, 1.5));
        let p: Vec<B::Buf> = (0..2).map(|m| buffer_from(b, &net.init_params(60 + m, draws::NET_PI))).collect();
        let alloc =
            || -> Vec<B::Buf> { net.layers().map(|l| buffer_from(b, &vec![3.0; rows * l.out_dim + 1])).collect() };
        let chain = |params: &B::Buf| -> Vec<Vec<f32>> {
            let mut outs = alloc();
            for l in 0..net.n_layers() {
                let (done, rest) = outs.split_at_mut(l);
                let input = if l == 0 { &x } else { &done[l - 1] };
                b.linear_forward(net.layer(l), params, input, rows, net.act(l), &mut rest[0]);
            }
            outs.iter().map(|o| b.download(o)).collect()
        };
        let want: Vec<Vec<Vec<f32>>> = p.iter().map(chain).collect();
        let mut one = alloc();
        b.mlp_forward(&net, &p[0], &x, rows, &mut one);
        let got: Vec<Vec<f32>> = one.iter().map(|o| b.download(o)).collect();
        assert_eq!(got, want[0], "mlp_forward {sizes:?} rows {rows}");
        let (mut o0, mut o1) = (alloc(), alloc());
        b.mlp_forward_pair(&net, [&p[0], &p[1]], &x, rows, [&mut o0, &mut o1]);
        for (m, o) in [(0, &o0), (1, &o1)] {
            let got: Vec<Vec<f32>> = o.iter().map(|o| b.download(o)).collect();
            assert_eq!(got, want[m], "mlp_forward_pair member {m} {sizes:?} rows {rows}");
        }
        // Two networks that differ in the head's width only (V and π): each its own chain.
        let mut sizes2 = sizes.clone();
        *sizes2.last_mut().unwrap() += 3;
        let net2 = MlpLayout::new(sizes2.clone());
        let p2 = buffer_from(b, &net2.init_params(77, draws::NET_PI));
        let alloc2 =
            || -> Vec<B::Buf> { net2.layers().map(|l| buffer_from(b, &vec![3.0; rows * l.out_dim + 1])).collect() };
        let mut want2 = alloc2();
        b.mlp_forward(&net2, &p2, &x, rows, &mut want2);
        let want2: Vec<Vec<f32>> = want2.iter().map(|o| b.download(o)).collect();
        for (nets, ps, first_is_2) in [([&net, &net2], [&p[0], &p2], false), ([&net2, &net], [&p2, &p[0]], true)] {
            let (mut t0, mut t1) = if first_is_2 { (alloc2(), alloc()) } else { (alloc(), alloc2()) };
            b.mlp_forward_two(nets, ps, &x, rows, [&mut t0, &mut t1]);
            let (g0, g1): (Vec<Vec<f32>>, Vec<Vec<f32>>) =
                (t0.iter().map(|o| b.download(o)).collect(), t1.iter().map(|o| b.download(o)).collect());
            let (w0, w1) = if first_is_2 { (&want2, &want[0]) } else { (&want[0], &want2) };
            assert_eq!(&g0, w0, "mlp_forward_two member 0 {sizes:?} / {sizes2:?} rows {rows}");
            assert_eq!(&g1, w1, "mlp_forward_two member 1 {sizes:?} / {sizes2:?} rows {rows}");
        }
    }
}

/// A gradient step's first forwards recorded back to back with nothing read in between — the
/// policy and value heads on s, a forward that reads the policy head, a critic pair on (s, a),
/// the K value target sets on s' — bitwise what each gives recorded alone (a [`Backend::flush`]
/// after every op). A GPU backend may run independent ones as one dispatch (the wgpu backend
/// does); the one that reads the policy head must still see it complete.
/// Returns the outputs, for backends that also check how they were recorded.
pub fn mlp_forwards_in_sequence<B: Backend>(b: &B) -> Vec<Vec<f32>> {
    let mut rng = TestRng::new(31);
    let (rows, obs, act) = (37usize, 11usize, 3usize);
    let hidden = [64usize, 40];
    let q = MlpLayout::with_hidden(obs + act, &hidden, 1);
    let pi = MlpLayout::with_hidden(obs, &hidden, 2 * act);
    let v = MlpLayout::with_hidden(obs, &hidden, 1);
    let after = MlpLayout::with_hidden(2 * act, &hidden, 2); // reads π's head
    let (s, sa, s2) = (
        buffer_from(b, &rng.vec(rows * obs, -1.5, 1.5)),
        buffer_from(b, &rng.vec(rows * (obs + act), -1.5, 1.5)),
        buffer_from(b, &rng.vec(rows * obs, -1.5, 1.5)),
    );
    let r = buffer_from(b, &rng.vec(rows, -1.0, 1.0));
    let d = buffer_from(b, &(0..rows).map(|i| (i % 4 == 0) as u32 as f32).collect::<Vec<_>>());
    let pq = [buffer_from(b, &q.init_params(1, draws::NET_Q1)), buffer_from(b, &q.init_params(1, draws::NET_Q2))];
    let (ppi, pv) =
        (buffer_from(b, &pi.init_params(1, draws::NET_PI)), buffer_from(b, &v.init_params(1, draws::NET_V)));
    let pafter = buffer_from(b, &after.init_params(2, draws::NET_PI));
    // K = 3 target sets as the learner holds them: the current target alone, two snapshots in one
    // ring buffer.
    let vt = buffer_from(b, &v.init_params(3, draws::NET_V));
    let ring = buffer_from(b, &[v.init_params(4, draws::NET_V), v.init_params(5, draws::NET_V)].concat());
    let sets = [(&vt, 0), (&ring, 0), (&ring, v.n_params())];
    let alloc = |net: &MlpLayout| -> Vec<B::Buf> {
        net.layers().map(|l| buffer_from(b, &vec![3.0; rows * l.out_dim + 1])).collect()
    };
    let run = |alone: bool| -> Vec<Vec<f32>> {
        let gap = || {
            if alone {
                b.flush();
            }
        };
        let (mut q0, mut q1, mut tpi, mut tv, mut ta) = (alloc(&q), alloc(&q), alloc(&pi), alloc(&v), alloc(&after));
        let mut y = buffer_from(b, &vec![3.0; rows]);
        b.mlp_forward_two([&pi, &v], [&ppi, &pv], &s, rows, [&mut tpi, &mut tv]);
        gap();
        b.mlp_forward(&after, &pafter, &tpi[pi.n_layers() - 1], rows, &mut ta);
        gap();
        b.mlp_forward_pair(&q, [&pq[0], &pq[1]], &sa, rows, [&mut q0, &mut q1]);
        gap();
        b.averaged_value_target(&v, &sets, &s2, &r, &d, 0.99, rows, &mut y);
        let mut out: Vec<Vec<f32>> =
            [&q0, &q1, &tpi, &tv, &ta].iter().flat_map(|t| t.iter().map(|o| b.download(o))).collect();
        out.push(b.download(&y));
        out
    };
    let together = run(false);
    assert_eq!(together, run(true), "forwards recorded back to back differ from each recorded alone");
    together
}

/// The critics' loss recorded right after the averaged target that forms its y (the order of a
/// gradient step, which the wgpu backend records as one dispatch), and a fused forward that
/// reads y right after the target: bitwise the same ops recorded with a flush after each, for
/// both variants' targets at K = 1 and 3 (the sets held as the learner holds them: the current
/// target alone, the snapshots in one ring buffer). Returns every case's values.
pub fn critic_loss_after_averaged_target<B: Backend>(b: &B) -> Vec<Vec<f32>> {
    let mut rng = TestRng::new(33);
    let (rows, obs, act) = (37usize, 11usize, 3usize);
    let v = MlpLayout::with_hidden(obs, &[64, 40], 1);
    let q = MlpLayout::with_hidden(obs + act, &[64, 40], 1);
    let on_y = MlpLayout::with_hidden(1, &[64, 40], 1); // mergeable with the K-set forward
    let s2 = buffer_from(b, &rng.vec(rows * obs, -1.5, 1.5));
    let s2a2 = buffer_from(b, &rng.vec(rows * (obs + act), -1.5, 1.5));
    let r = buffer_from(b, &rng.vec(rows, -1.0, 1.0));
    let d = buffer_from(b, &(0..rows).map(|i| (i % 4 == 0) as u32 as f32).collect::<Vec<_>>());
    let logp2 = buffer_from(b, &rng.vec(rows, -3.0, 1.0));
    let alpha = buffer_from(b, &[0.2]);
    let pred = [buffer_from(b, &rng.vec(rows, -2.0, 2.0)), buffer_from(b, &rng.vec(rows, -2.0, 2.0))];
    let p_on_y = buffer_from(b, &on_y.init_params(7, draws::NET_V));
    let mut all = vec![];
    for twin in [false, true] {
        for k in [1usize, 3] {
            let net = if twin { &q } else { &v };
            let np = net.n_params();
            let t = [
                buffer_from(b, &net.init_params(1, draws::NET_Q1)),
                buffer_from(b, &net.init_params(1, draws::NET_Q2)),
            ];
            let mut snaps: Vec<f32> =
                (0..2 * (k - 1)).flat_map(|i| net.init_params(2 + i as u64, draws::NET_V)).collect();
            snaps.push(0.0);
            let ring = buffer_from(b, &snaps);
            let target = |y: &mut B::Buf| {
                if twin {
                    let mut sets = vec![[(&t[0], 0), (&t[1], 0)]];
                    sets.extend((0..k - 1).map(|i| [(&ring, 2 * i * np), (&ring, (2 * i + 1) * np)]));
                    b.averaged_twin_q_target(net, &sets, &s2a2, &logp2, &alpha, &r, &d, 0.99, rows, y);
                } else {
                    let mut sets = vec![(&t[0], 0)];
                    sets.extend((0..k - 1).map(|i| (&ring, i * np)));
                    b.averaged_value_target(net, &sets, &s2, &r, &d, 0.99, rows, y);
                }
            };
            let run = |alone: bool| -> Vec<Vec<f32>> {
                let gap = || {
                    if alone {
                        b.flush();
                    }
                };
                let fresh = |n: usize| buffer_from(b, &vec![3.0; n]);
                let (mut y, mut g0, mut g1, mut met) = (fresh(rows), fresh(rows), fresh(rows), fresh(4));
                target(&mut y);
                gap();
                b.half_mse_grad_pair(rows, [&pred[0], &pred[1]], &y, [&mut g0, &mut g1], &mut met, [2, 0]);
                gap();
                let (mut y2, mut tape) =
                    (fresh(rows), on_y.layers().map(|l| fresh(rows * l.out_dim)).collect::<Vec<_>>());
                target(&mut y2);
                gap();
                b.mlp_forward(&on_y, &p_on_y, &y2, rows, &mut tape);
                let mut out = vec![b.download(&y), b.download(&g0), b.download(&g1), b.download(&met), b.download(&y2)];
                out.extend(tape.iter().map(|o| b.download(o)));
                out
            };
            let together = run(false);
            assert_eq!(together, run(true), "twin {twin} K={k}: ops recorded back to back differ from each alone");
            assert_eq!(together[0], together[4], "twin {twin} K={k}: the same target twice");
            all.extend(together);
        }
    }
    all
}

/// The step's policy sample recorded right after the forward that computes its head (SAC-v1's
/// critics on (s, a), then π and V on s, then ã ~ π(·|s); which the wgpu backend records as one
/// dispatch, the sample drawn in the head's workgroups): bitwise the same ops recorded with a
/// flush between — at batches that are not a multiple of a row tile, with π alone, with a head
/// too wide for the kernel's per-output path (which must not join), with the sample's concat
/// buffer being the forward's input (which must not join: the forward reads the old values), and
/// SAC-v2's two samples after π on s' and on s (both joining; with the critics beside, which
/// leave no output bindings for them).
pub fn policy_sample_after_forward<B: Backend>(b: &B) {
    use super::NoiseAt;
    let mut rng = TestRng::new(38);
    let obs = 11usize;
    // (rows, A, hidden, the critics before π, clash, SAC-v2's two samples)
    let cases = [
        (37usize, 3usize, [64usize, 40], true, false, false),
        (300, 2, [32, 32], false, false, false),
        (256, 6, [64, 64], true, false, false),
        (37, 17, [40, 40], false, false, false),
        (37, 3, [64, 40], false, true, false),
        (64, 3, [64, 40], true, false, true),
        (64, 3, [64, 40], false, false, true),
    ];
    for (rows, na, hidden, critics, clash, two) in cases {
        let pi = MlpLayout::with_hidden(obs, &hidden, 2 * na);
        let v = MlpLayout::with_hidden(obs, &hidden, 1);
        let q = MlpLayout::with_hidden(obs + na, &hidden, 1);
        let (ppi, pv) =
            (buffer_from(b, &pi.init_params(1, draws::NET_PI)), buffer_from(b, &v.init_params(1, draws::NET_V)));
        let pq = [buffer_from(b, &q.init_params(1, draws::NET_Q1)), buffer_from(b, &q.init_params(1, draws::NET_Q2))];
        let (s0, s2, sa) = (
            rng.vec(rows * (obs + na), -1.5, 1.5),
            buffer_from(b, &rng.vec(rows * obs, -1.5, 1.5)),
            buffer_from(b, &rng.vec(rows * (obs + na), -1.5, 1.5)),
        );
        let noise = NoiseAt { seed: 9, stream: streams::UPDATE_NOISE, step: 4, elem_offset: 5 };
        let run = |alone: bool| -> Vec<Vec<f32>> {
            let fresh = |n: usize| buffer_from(b, &vec![3.0; n]);
            let tape = |net: &MlpLayout| -> Vec<B::Buf> { net.layers().map(|l| fresh(rows * l.out_dim)).collect() };
            let (mut tq0, mut tq1, mut tpi, mut tv, mut tpi2) = (tape(&q), tape(&q), tape(&pi), tape(&v), tape(&pi));
            // s (obs + A wide: the learner's concat(s, ã) holds s in its first columns)
            let mut spa = buffer_from(b, &s0);
            let (mut eps, mut a, mut lp) = (fresh(rows * na), fresh(rows * na), fresh(rows));
            let (mut eps2, mut a2, mut lp2, mut s2a2) =
                (fresh(rows * na), fresh(rows * na), fresh(rows), fresh(rows * (obs + na)));
            let gap = || {
                if alone {
                    b.flush();
                }
            };
            // π on s (the clash case: a π on spa itself, which the sample then writes). Every
            // buffer is made before the first op: an upload records what is held back.
            let x = buffer_from(b, &s0[..rows * obs]);
            let pi_spa = MlpLayout::with_hidden(obs + na, &hidden, 2 * na);
            let p_spa = buffer_from(b, &pi_spa.init_params(2, draws::NET_PI));
            if two {
                b.mlp_forward(&pi, &ppi, &s2, rows, &mut tpi2);
            }
            if critics {
                b.mlp_forward_pair(&q, [&pq[0], &pq[1]], &sa, rows, [&mut tq0, &mut tq1]);
            }
            if clash {
                b.mlp_forward(&pi_spa, &p_spa, &spa, rows, &mut tpi);
            } else if critics {
                b.mlp_forward_two([&pi, &v], [&ppi, &pv], &x, rows, [&mut tpi, &mut tv]);
            } else {
                b.mlp_forward(&pi, &ppi, &x, rows, &mut tpi);
            }
            gap();
            if two {
                let n2 = NoiseAt { elem_offset: (rows * na) as u32, ..noise };
                b.sample_policy_into(
                    rows,
                    na,
                    &tpi2[pi.n_layers() - 1],
                    n2,
                    &mut eps2,
                    &mut a2,
                    &mut lp2,
                    (&mut s2a2, obs + na, obs),
                );
                gap();
            }
            let head = &tpi[pi.n_layers() - 1];
            b.sample_policy_into(rows, na, head, noise, &mut eps, &mut a, &mut lp, (&mut spa, obs + na, obs));
            let outs = [&eps, &a, &lp, &spa, &eps2, &a2, &lp2, &s2a2];
            [&tq0, &tq1, &tpi, &tv, &tpi2].iter().flat_map(|t| t.iter()).chain(outs).map(|x| b.download(x)).collect()
        };
        let together = run(false);
        assert_eq!(
            together,
            run(true),
            "rows {rows} A {na} critics {critics} clash {clash} two {two}: back to back differ"
        );
    }
}

/// The critics' loss recorded right before SAC's soft losses and the temperature's loss (the order
/// of a gradient step, which the wgpu backend records as one dispatch while the losses are
/// independent): bitwise the same ops recorded with a flush after each — on a given target and on
/// the averaged targets the loss forms itself (SAC-v1's, K = 3; SAC-v2's twin pairs, K = 2, with
/// its policy loss alone), at batches that are not a multiple of a workgroup, and with the soft
/// losses writing what the critics' loss reads, or into its metrics slot (neither may join: the
/// later value is the one left).
pub fn soft_losses_after_critic_loss<B: Backend>(b: &B) {
    let mut rng = TestRng::new(34);
    let obs = 11usize;
    let v = MlpLayout::with_hidden(obs, &[64, 40], 1);
    let q = MlpLayout::with_hidden(obs + 3, &[64, 40], 1);
    let nets = |l: &MlpLayout, seeds: std::ops::Range<u64>| {
        buffer_from(b, &seeds.flat_map(|i| l.init_params(i, draws::NET_V)).collect::<Vec<_>>())
    };
    let (vt, v_ring, q_ring) = (nets(&v, 1..2), nets(&v, 2..4), nets(&q, 4..8));
    // (rows, target: 0 given / 1 SAC-v1's averaged / 2 SAC-v2's averaged, clash: 0 none / 1 the
    // soft losses write the critics' first prediction / 2 their first slot is the critics')
    for (rows, target, clash) in [(37usize, 0u8, 0u8), (300, 1, 0), (256, 2, 0), (37, 1, 1), (256, 0, 2), (37, 2, 2)] {
        let v1 = target != 2;
        let s2 = buffer_from(b, &rng.vec(rows * (obs + 3), -1.5, 1.5));
        let r = buffer_from(b, &rng.vec(rows, -1.0, 1.0));
        let d = buffer_from(b, &(0..rows).map(|i| (i % 4 == 0) as u32 as f32).collect::<Vec<_>>());
        let given = buffer_from(b, &rng.vec(rows, -2.0, 2.0));
        let pred: Vec<_> = (0..3).map(|_| rng.vec(rows, -2.0, 2.0)).collect();
        let (q1, q2) = (buffer_from(b, &rng.vec(rows, -2.0, 2.0)), buffer_from(b, &rng.vec(rows, -2.0, 2.0)));
        let (logp, logp2) = (buffer_from(b, &rng.vec(rows, -3.0, 1.0)), buffer_from(b, &rng.vec(rows, -3.0, 1.0)));
        let alpha = buffer_from(b, &[0.3]);
        let run = |alone: bool| -> Vec<Vec<f32>> {
            let fresh = |n: usize| buffer_from(b, &vec![3.0; n]);
            let (mut y, mut g0, mut g1, mut met) = (fresh(rows), fresh(rows), fresh(rows), fresh(6));
            let mut p: Vec<B::Buf> = pred.iter().map(|x| buffer_from(b, x)).collect();
            let (mut t, mut dv, mut gq1, mut gq2, mut glp, mut ga) =
                (fresh(rows), fresh(rows), fresh(rows), fresh(rows), fresh(rows), fresh(1));
            match target {
                0 => b.copy(&given, &mut y),
                1 => {
                    let sets = [(&vt, 0), (&v_ring, 0), (&v_ring, v.n_params())];
                    b.averaged_value_target(&v, &sets, &s2, &r, &d, 0.99, rows, &mut y);
                }
                _ => {
                    let sets = [
                        [(&q_ring, 0), (&q_ring, q.n_params())],
                        [(&q_ring, 2 * q.n_params()), (&q_ring, 3 * q.n_params())],
                    ];
                    b.averaged_twin_q_target(&q, &sets, &s2, &logp2, &alpha, &r, &d, 0.99, rows, &mut y);
                }
            }
            let [p0, p1, pv] = &mut p[..] else { unreachable!() };
            b.half_mse_grad_pair(rows, [&*p0, &*p1], &y, [&mut g0, &mut g1], &mut met, [1, 0]);
            if alone {
                b.flush();
            }
            let first = if clash == 2 { 1 } else { 2 };
            let soft = (&q1, &q2, &logp, &alpha);
            if v1 {
                let t_out = if clash == 1 { &mut *p0 } else { &mut t };
                b.value_and_policy_loss_grad(
                    rows,
                    pv,
                    soft,
                    (t_out, &mut dv),
                    (&mut gq1, &mut gq2, &mut glp),
                    &mut met,
                    [first, 3],
                );
            } else {
                let g_out = if clash == 1 { &mut *p0 } else { &mut gq1 };
                b.policy_loss_grad(rows, &q1, &q2, &logp, &alpha, g_out, &mut gq2, &mut glp, &mut met, first);
            }
            if alone {
                b.flush();
            }
            b.alpha_loss_grad(rows, &logp, &alpha, -3.0, &mut ga, &mut met, 4);
            let outs = [&y, &g0, &g1, &met, &t, &dv, &gq1, &gq2, &glp, &ga];
            outs.into_iter().chain(p.iter()).map(|x| b.download(x)).collect()
        };
        let together = run(false);
        assert_eq!(together, run(true), "rows {rows} target {target} clash {clash}: back to back differ");
    }
}

/// Two policy samples recorded back to back (SAC-v2's a' ~ π(·|s') and ã ~ π(·|s), which the wgpu
/// backend records as one dispatch): bitwise the same two with a flush between — of different
/// heads, noise slots and row counts, and with the second reading what the first writes (which
/// must not join).
pub fn policy_samples_back_to_back<B: Backend>(b: &B) {
    use super::NoiseAt;
    let mut rng = TestRng::new(36);
    for (rows1, rows2, na, dependent) in [(37usize, 37usize, 3usize, false), (300, 5, 2, false), (64, 64, 4, true)] {
        let heads = [
            buffer_from(b, &policy_head(&mut rng, rows1, na, true)),
            buffer_from(b, &policy_head(&mut rng, rows2, na, false)),
        ];
        let noise = NoiseAt { seed: 9, stream: streams::UPDATE_NOISE, step: 4, elem_offset: 0 };
        let o = 5;
        let run = |alone: bool| -> Vec<Vec<f32>> {
            let fresh = |n: usize| buffer_from(b, &vec![3.0; n]);
            let mut outs1 = [fresh(rows1 * na), fresh(rows1 * na), fresh(rows1), fresh(rows1 * 2 * na)];
            let mut outs2 = [fresh(rows2 * na), fresh(rows2 * na), fresh(rows2), fresh(rows2 * (o + na))];
            let [e1, a1, l1, s1] = &mut outs1;
            b.sample_policy_into(rows1, na, &heads[0], noise, e1, a1, l1, (s1, 2 * na, 0));
            if alone {
                b.flush();
            }
            // The dependent case samples from the first sample's concat buffer, a rows × 2A "head".
            let head2 = if dependent { &*s1 } else { &heads[1] };
            let [e2, a2, l2, s2] = &mut outs2;
            let noise2 = NoiseAt { elem_offset: (rows1 * na) as u32, ..noise };
            b.sample_policy_into(rows2, na, head2, noise2, e2, a2, l2, (s2, o + na, o));
            outs1.iter().chain(&outs2).map(|x| b.download(x)).collect()
        };
        let together = run(false);
        assert_eq!(together, run(true), "rows {rows1} + {rows2} A {na} dependent {dependent}: back to back differ");
    }
}

/// The temperature's loss recorded right after SAC's soft losses on the same log π and α (the
/// order of a gradient step with a learned α, which the wgpu backend records as one dispatch):
/// bitwise the same ops with a flush between — after SAC-v1's value and policy losses and after
/// SAC-v2's policy loss alone, and with the temperature's gradient written where the soft losses
/// write, or its log π another buffer (neither may join).
pub fn temperature_loss_after_soft_losses<B: Backend>(b: &B) {
    let mut rng = TestRng::new(37);
    for (n, v1, case) in [(37usize, true, 0u8), (300, false, 0), (256, true, 1), (37, false, 2)] {
        let (q1, q2, pred) = (rng.vec(n, -2.0, 2.0), rng.vec(n, -2.0, 2.0), rng.vec(n, -2.0, 2.0));
        let (q1, q2, pred) = (buffer_from(b, &q1), buffer_from(b, &q2), buffer_from(b, &pred));
        let (logp, other_logp) = (buffer_from(b, &rng.vec(n, -3.0, 1.0)), buffer_from(b, &rng.vec(n, -3.0, 1.0)));
        let alpha = buffer_from(b, &[0.3]);
        let run = |alone: bool| -> Vec<Vec<f32>> {
            let fresh = |k: usize| buffer_from(b, &vec![3.0; k]);
            let (mut vt, mut dv, mut g1, mut g2, mut gl) = (fresh(n), fresh(n), fresh(n), fresh(n), fresh(n));
            let (mut met, mut g_alpha) = (fresh(6), fresh(1));
            let soft = (&q1, &q2, &logp, &alpha);
            if v1 {
                b.value_and_policy_loss_grad(
                    n,
                    &pred,
                    soft,
                    (&mut vt, &mut dv),
                    (&mut g1, &mut g2, &mut gl),
                    &mut met,
                    [1, 3],
                );
            } else {
                b.policy_loss_grad(n, &q1, &q2, &logp, &alpha, &mut g1, &mut g2, &mut gl, &mut met, 3);
            }
            if alone {
                b.flush();
            }
            let lp = if case == 2 { &other_logp } else { &logp };
            let g = if case == 1 { &mut gl } else { &mut g_alpha };
            b.alpha_loss_grad(n, lp, &alpha, -2.5, g, &mut met, 4);
            [&vt, &dv, &g1, &g2, &gl, &met, &g_alpha].iter().map(|x| b.download(x)).collect()
        };
        let together = run(false);
        assert_eq!(together, run(true), "n {n} SAC-v1 {v1} case {case}: back to back differ");
    }
}

/// The tanh-Gaussian backward of the summed action gradient recorded right after the critics'
/// input-layer backward that forms it (the order of a gradient step, which the wgpu backend
/// records as one dispatch): bitwise the same ops recorded with a flush between — at batches that
/// are not a multiple of a tile, with the action columns anywhere in the input, with a saturated
/// log σ, and with a d_head that the input-layer backward reads and a g_a it does not form
/// (neither may join).
pub fn tanh_backward_after_action_gradient<B: Backend>(b: &B) {
    let mut rng = TestRng::new(35);
    for &(rows, obs, na, no, case) in
        &[(37usize, 9usize, 4usize, 40usize, 0u8), (256, 17, 6, 64, 0), (5, 3, 2, 8, 1), (37, 9, 4, 40, 2)]
    {
        let layer = Layer { in_dim: obs + na, out_dim: no, offset: 2 };
        let np = 2 + layer.n_params();
        let p: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(np, -0.5, 0.5))).collect();
        let x: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * (obs + na), -1.0, 1.0))).collect();
        let dy: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * no, -1.0, 1.0))).collect();
        let dy2: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * no.max(2 * na), -1.0, 1.0))).collect();
        let head = buffer_from(b, &policy_head(&mut rng, rows, na, true));
        let (eps, a) =
            (buffer_from(b, &rng.vec(rows * na, -2.0, 2.0)), buffer_from(b, &rng.vec(rows * na, -0.99, 0.99)));
        let g_logp = buffer_from(b, &rng.vec(rows, -1.0, 1.0));
        let other_g_a = buffer_from(b, &rng.vec(rows * na, -1.0, 1.0));
        let run = |alone: bool| -> Vec<Vec<f32>> {
            let fresh = |n: usize| buffer_from(b, &vec![6.0; n]);
            let (mut g0, mut g1, mut g_a, mut d_head) = (fresh(np), fresh(np), fresh(rows * na), fresh(rows * 2 * na));
            let mut dy2b = [b.alloc(b.buf_len(&dy2[0])), b.alloc(b.buf_len(&dy2[1]))];
            for m in 0..2 {
                b.copy(&dy2[m], &mut dy2b[m]);
            }
            let [d20, d21] = &mut dy2b;
            b.linear_backward_params_pair_and_sum(
                layer,
                [&p[0], &p[1]],
                [&x[0], &x[1]],
                [&dy[0], &dy[1]],
                rows,
                [&mut g0, &mut g1],
                ([&*d20, &*d21], obs, na, &mut g_a),
            );
            if alone {
                b.flush();
            }
            let (ga_in, out) = match case {
                1 => (&g_a, &mut *d20), // d_head is what the input-layer backward read as dy2
                2 => (&other_g_a, &mut d_head),
                _ => (&g_a, &mut d_head),
            };
            b.tanh_gaussian_backward(rows, na, &head, &eps, &a, ga_in, &g_logp, out);
            [&g0, &g1, &g_a, &d_head, &dy2b[0]].iter().map(|t| b.download(t)).collect()
        };
        let together = run(false);
        assert_eq!(together, run(true), "rows {rows} A {na} case {case}: back to back differ");
    }
}

/// [`Backend::linear_backward`] / [`Backend::linear_backward_pair`] are bitwise the parameter
/// gradient followed by the masked data gradient, [`Backend::linear_backward_pair_beside`]
/// those plus the data gradient of a second batch, and [`Backend::linear_backward_two`] two
/// single ops of different layers (hidden layers of several shapes, the thin
/// value head, a batch that is not a multiple of any tile).
pub fn layer_backward_fused<B: Backend>(b: &B) {
    let mut rng = TestRng::new(28);
    // (96, 40, 1): a critic's head at a batch whose weight gradient sums 8 ranges beside the
    // one-range data gradients (the k-group spread of `WgpuOptions::kgroup_spread`).
    for &(rows, ni, no) in
        &[(5usize, 16usize, 16usize), (70, 64, 40), (37, 48, 1), (256, 32, 64), (19, 3, 17), (96, 40, 1)]
    {
        let layer = Layer { in_dim: ni, out_dim: no, offset: 7 };
        let np = 7 + layer.n_params() + 2;
        let p: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(np, -0.5, 0.5))).collect();
        let x: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * ni, -1.0, 1.0))).collect();
        let dy: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * no, -1.0, 1.0))).collect();
        let fresh = |n: usize| -> [B::Buf; 2] { [0, 1].map(|_| buffer_from(b, &vec![6.0; n])) };
        // Reference: the two single ops per member.
        let (mut gw, mut dw) = (fresh(np), fresh(rows * ni));
        for m in 0..2 {
            b.linear_backward_params(layer, &x[m], &dy[m], rows, &mut gw[m]);
            b.linear_backward_data(layer, &p[m], &dy[m], rows, Some(&x[m]), &mut dw[m]);
        }
        let (mut g1, mut d1) = (fresh(np), fresh(rows * ni));
        b.linear_backward(layer, &p[0], &x[0], &dy[0], rows, &mut g1[0], &mut d1[0]);
        assert_eq!(b.download(&g1[0]), b.download(&gw[0]), "linear_backward grads {rows}x{ni}->{no}");
        assert_eq!(b.download(&d1[0]), b.download(&dw[0]), "linear_backward dx {rows}x{ni}->{no}");
        let (mut g2, mut d2) = (fresh(np), fresh(rows * ni));
        let [ga, gb] = &mut g2;
        let [da, db] = &mut d2;
        b.linear_backward_pair(layer, [&p[0], &p[1]], [&x[0], &x[1]], [&dy[0], &dy[1]], rows, [ga, gb], [da, db]);
        for m in 0..2 {
            assert_eq!(
                b.download(&g2[m]),
                b.download(&gw[m]),
                "linear_backward_pair grads member {m} {rows}x{ni}->{no}"
            );
            assert_eq!(b.download(&d2[m]), b.download(&dw[m]), "linear_backward_pair dx member {m} {rows}x{ni}->{no}");
        }
        // linear_backward_pair_beside: the same pair plus a masked data gradient of a second batch.
        let x2: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * ni, -1.0, 1.0))).collect();
        let dy2: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * no, -1.0, 1.0))).collect();
        let mut dw2 = fresh(rows * ni);
        for m in 0..2 {
            b.linear_backward_data(layer, &p[m], &dy2[m], rows, Some(&x2[m]), &mut dw2[m]);
        }
        let (mut g3, mut d3, mut e3) = (fresh(np), fresh(rows * ni), fresh(rows * ni));
        let ([ga, gb], [da, db], [ea, eb]) = (&mut g3, &mut d3, &mut e3);
        let beside = DataGradPair { dy: [&dy2[0], &dy2[1]], relu_input: [&x2[0], &x2[1]], dx: [ea, eb] };
        b.linear_backward_pair_beside(
            layer,
            [&p[0], &p[1]],
            [&x[0], &x[1]],
            [&dy[0], &dy[1]],
            rows,
            [ga, gb],
            [da, db],
            beside,
        );
        for m in 0..2 {
            let what = format!("linear_backward_pair_beside member {m} {rows}x{ni}->{no}");
            assert_eq!(b.download(&g3[m]), b.download(&gw[m]), "{what}: grads");
            assert_eq!(b.download(&d3[m]), b.download(&dw[m]), "{what}: dx");
            assert_eq!(b.download(&e3[m]), b.download(&dw2[m]), "{what}: dx of the second batch");
        }
    }
    // linear_backward_params_pair_and_sum: the critics' input layer (weight gradients of one
    // batch, the summed action columns of another's input gradient).
    for &(rows, ni, no, off, cols) in
        &[(256usize, 23usize, 64usize, 17usize, 6usize), (37, 9, 40, 5, 4), (5, 6, 8, 0, 6)]
    {
        let layer = Layer { in_dim: ni, out_dim: no, offset: 2 };
        let np = 2 + layer.n_params();
        let p: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(np, -0.5, 0.5))).collect();
        let x: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * ni, -1.0, 1.0))).collect();
        let dy: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * no, -1.0, 1.0))).collect();
        let dy2: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * no, -1.0, 1.0))).collect();
        let fresh = |n: usize| -> [B::Buf; 2] { [0, 1].map(|_| buffer_from(b, &vec![6.0; n])) };
        let (mut gw, mut sw) = (fresh(np), buffer_from(b, &vec![6.0; rows * cols]));
        {
            let [g0, g1] = &mut gw;
            b.linear_backward_params_pair(layer, [&x[0], &x[1]], [&dy[0], &dy[1]], rows, [g0, g1]);
            b.linear_backward_data_pair_sum(layer, [&p[0], &p[1]], [&dy2[0], &dy2[1]], rows, off, cols, &mut sw);
        }
        let (mut g3, mut s3) = (fresh(np), buffer_from(b, &vec![6.0; rows * cols]));
        let [g0, g1] = &mut g3;
        let sum = ([&dy2[0], &dy2[1]], off, cols, &mut s3);
        b.linear_backward_params_pair_and_sum(
            layer,
            [&p[0], &p[1]],
            [&x[0], &x[1]],
            [&dy[0], &dy[1]],
            rows,
            [g0, g1],
            sum,
        );
        let what = format!("linear_backward_params_pair_and_sum {rows}x{ni}->{no} cols {off}+{cols}");
        for m in 0..2 {
            assert_eq!(b.download(&g3[m]), b.download(&gw[m]), "{what}: grads of member {m}");
        }
        assert_eq!(b.download(&s3), b.download(&sw), "{what}: the summed columns");
    }
    // linear_backward_two: two different layers on one input width (π's and V's heads; a hidden
    // pair of different widths; one pair whose members want different tilings).
    for &(rows, ni, no) in
        &[(37usize, 48usize, [12usize, 1usize]), (70, 64, [40, 24]), (40, 32, [1, 20]), (96, 40, [6, 1])]
    {
        let layers = [Layer { in_dim: ni, out_dim: no[0], offset: 3 }, Layer { in_dim: ni, out_dim: no[1], offset: 0 }];
        let np = |m: usize| layers[m].offset + layers[m].n_params() + 1;
        let p: Vec<B::Buf> = (0..2).map(|m| buffer_from(b, &rng.vec(np(m), -0.5, 0.5))).collect();
        let x: Vec<B::Buf> = (0..2).map(|_| buffer_from(b, &rng.vec(rows * ni, -1.0, 1.0))).collect();
        let dy: Vec<B::Buf> = (0..2).map(|m| buffer_from(b, &rng.vec(rows * no[m], -1.0, 1.0))).collect();
        let fresh = |n: [usize; 2]| -> [B::Buf; 2] { [0, 1].map(|m| buffer_from(b, &vec![6.0; n[m]])) };
        let (mut gw, mut dw) = (fresh([np(0), np(1)]), fresh([rows * ni; 2]));
        for m in 0..2 {
            b.linear_backward(layers[m], &p[m], &x[m], &dy[m], rows, &mut gw[m], &mut dw[m]);
        }
        let (mut g2, mut d2) = (fresh([np(0), np(1)]), fresh([rows * ni; 2]));
        let ([ga, gb], [da, db]) = (&mut g2, &mut d2);
        b.linear_backward_two(layers, [&p[0], &p[1]], [&x[0], &x[1]], [&dy[0], &dy[1]], rows, [ga, gb], [da, db]);
        for m in 0..2 {
            let what = format!("linear_backward_two member {m} {rows}x{ni}->{no:?}");
            assert_eq!(b.download(&g2[m]), b.download(&gw[m]), "{what}: grads");
            assert_eq!(b.download(&d2[m]), b.download(&dw[m]), "{what}: dx");
        }
    }
}

/// [`Backend::half_mse_grad_pair`] is bitwise two [`Backend::half_mse_grad`] calls.
pub fn half_mse_grad_pair<B: Backend>(b: &B) {
    let mut rng = TestRng::new(22);
    for n in [1usize, 17, 256, 1000] {
        let (p0, p1, t) = (rng.vec(n, -3.0, 3.0), rng.vec(n, -3.0, 3.0), rng.vec(n, -3.0, 3.0));
        let (p0, p1, t) = (buffer_from(b, &p0), buffer_from(b, &p1), buffer_from(b, &t));
        let (mut g0, mut g1, mut met) = (b.alloc(n), b.alloc(n), b.alloc(4));
        b.half_mse_grad_pair(n, [&p0, &p1], &t, [&mut g0, &mut g1], &mut met, [3, 1]);
        let (mut h0, mut h1, mut met2) = (b.alloc(n), b.alloc(n), b.alloc(4));
        b.half_mse_grad(n, &p0, &t, &mut h0, &mut met2, 3);
        b.half_mse_grad(n, &p1, &t, &mut h1, &mut met2, 1);
        assert_eq!(b.download(&met), b.download(&met2), "n {n}: losses");
        assert_eq!(b.download(&g0), b.download(&h0), "n {n}: grad 0");
        assert_eq!(b.download(&g1), b.download(&h1), "n {n}: grad 1");
    }
}

/// Adam against values computed by hand (lr 0.1, β = (0.9, 0.999), ε = 1e-8):
///
/// element 0, p₀ = 1, g₁ = 0.5, g₂ = −1:
/// * t = 1: m = 0.05, v = 0.00025, step_size = 0.1/(1−0.9) = 1, √(1−0.999) = 0.0316227766,
///   denom = √0.00025/0.0316227766 + 1e-8 = 0.50000001, p = 1 − 0.05/0.50000001 = 0.900000002.
/// * t = 2: m = 0.045 − 0.1 = −0.055, v = 0.00024975 + 0.001 = 0.00124975,
///   step_size = 0.1/0.19 = 0.5263157895, √(1−0.998001) = 0.0447101778,
///   denom = 0.0353517963/0.0447101778 + 1e-8 = 0.7906880609,
///   p = 0.900000002 + 0.5263157895·0.055/0.7906880609 = 0.9366103542.
///
/// element 1, p₀ = −2, g = 0 twice: m = v = 0, p stays −2.
/// element 2, p₀ = 0.5, g₁ = g₂ = 1e-3: t = 1: m = 1e-4, v = 1e-9,
///   denom = 3.16227766e-5/0.0316227766 + 1e-8 = 0.00100001, p = 0.5 − 1e-4/0.00100001 = 0.4000009999;
///   t = 2: m = 1.9e-4, v = 1.999e-9, denom = √1.999e-9/0.0447101778 + 1e-8 = 0.00100001,
///   p = 0.4000009999 − 0.5263157895·1.9e-4/0.00100001 = 0.3000019999.
pub fn adam_golden<B: Backend>(b: &B) {
    let mut p = buffer_from(b, &[1.0, -2.0, 0.5]);
    let (mut m, mut v) = (b.alloc(3), b.alloc(3));
    let h1 = AdamStep::new(0.1, 0.9, 0.999, 1e-8, 1);
    assert_eq!(h1.step_size, 1.0f64 as f32);
    assert_eq!(h1.bias_c2_sqrt, 0.031_622_776_6f64 as f32);
    b.adam(&mut p, &buffer_from(b, &[0.5, 0.0, 1e-3]), &mut m, &mut v, h1);
    assert_close("adam t=1 p", &b.download(&p), &[0.900000002, -2.0, 0.4000009999], 2e-7, 0.0);
    assert_close("adam t=1 m", &b.download(&m), &[0.05, 0.0, 1e-4], 1e-6, 0.0);
    assert_close("adam t=1 v", &b.download(&v), &[0.00025, 0.0, 1e-9], 1e-6, 0.0);
    let h2 = AdamStep::new(0.1, 0.9, 0.999, 1e-8, 2);
    b.adam(&mut p, &buffer_from(b, &[-1.0, 0.0, 1e-3]), &mut m, &mut v, h2);
    assert_close("adam t=2 p", &b.download(&p), &[0.9366103542, -2.0, 0.3000019999], 2e-7, 0.0);
    assert_close("adam t=2 m", &b.download(&m), &[-0.055, 0.0, 1.9e-4], 1e-6, 0.0);
    assert_close("adam t=2 v", &b.download(&v), &[0.00124975, 0.0, 1.999e-9], 1e-6, 0.0);
}

/// Adam over many steps on random gradients against an f64 transcription of the formula.
pub fn adam_matches_reference<B: Backend>(b: &B) {
    let mut rng = TestRng::new(14);
    let n = 1000;
    let p0 = rng.vec(n, -1.0, 1.0);
    let mut pb = buffer_from(b, &p0);
    let (mut mb, mut vb) = (b.alloc(n), b.alloc(n));
    let (mut p, mut m, mut v) = (to64(&p0), vec![0.0f64; n], vec![0.0f64; n]);
    let (lr, b1, b2, eps) = (3e-4f64, 0.9f64, 0.999f64, 1e-8f64);
    for t in 1..=20u64 {
        let g = rng.vec(n, -2.0, 2.0);
        b.adam(&mut pb, &buffer_from(b, &g), &mut mb, &mut vb, AdamStep::new(lr, b1, b2, eps, t));
        for i in 0..n {
            let gi = g[i] as f64;
            m[i] = b1 * m[i] + (1.0 - b1) * gi;
            v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
            let mh = m[i] / (1.0 - b1.powi(t as i32));
            let vh = v[i] / (1.0 - b2.powi(t as i32));
            p[i] -= lr * mh / (vh.sqrt() + eps);
        }
    }
    assert_close("adam p", &b.download(&pb), &p, 0.0, 2e-6);
    assert_close("adam m", &b.download(&mb), &m, 1e-4, 1e-7);
    assert_close("adam v", &b.download(&vb), &v, 1e-4, 1e-8);
}

/// `target ← τ·online + (1 − τ)·target`.
pub fn polyak<B: Backend>(b: &B) {
    let mut rng = TestRng::new(15);
    let n = 77;
    let (t0, o) = (rng.vec(n, -1.0, 1.0), rng.vec(n, -1.0, 1.0));
    let mut tb = buffer_from(b, &t0);
    let tau = 5e-3f32;
    b.polyak(&mut tb, &buffer_from(b, &o), tau);
    let want: Vec<f64> = (0..n).map(|i| tau as f64 * o[i] as f64 + (1.0 - tau as f64) * t0[i] as f64).collect();
    assert_close("polyak", &b.download(&tb), &want, 1e-6, 1e-7);
    let mut tb = buffer_from(b, &t0);
    b.polyak(&mut tb, &buffer_from(b, &o), 1.0);
    assert_eq!(b.download(&tb), o, "τ = 1 copies");
}

/// [`Backend::adam_many`] is bitwise [`Backend::adam`] per member followed by its
/// [`Backend::polyak`] (members of different sizes, some with targets, more members than a GPU
/// dispatch takes, a one-element member like log α).
pub fn adam_many<B: Backend>(b: &B) {
    use super::AdamSet;
    let mut rng = TestRng::new(24);
    let sizes = [1000usize, 1, 300, 257, 5, 64];
    let polyaks = [Some(0.005f32), None, Some(0.3), None, None, Some(1.0)];
    let make = |rng: &mut TestRng| -> Vec<[B::Buf; 5]> {
        sizes
            .iter()
            .map(|&n| {
                [
                    buffer_from(b, &rng.vec(n, -1.0, 1.0)),
                    buffer_from(b, &rng.vec(n, -2.0, 2.0)),
                    buffer_from(b, &rng.vec(n, -0.1, 0.1)),
                    buffer_from(b, &rng.vec(n, 0.0, 0.1)),
                    buffer_from(b, &rng.vec(n, -1.0, 1.0)),
                ]
            })
            .collect()
    };
    let mut r2 = TestRng::new(24);
    let (mut a, mut c) = (make(&mut rng), make(&mut r2));
    for t in 1..=3u64 {
        let h = AdamStep::new(3e-3, 0.9, 0.999, 1e-8, t);
        let mut sets: Vec<AdamSet<'_, B>> = a
            .iter_mut()
            .zip(polyaks)
            .map(|([p, g, m, v, tg], pol)| AdamSet { p, g: &*g, m, v, polyak: pol.map(|tau| (tg, tau)) })
            .collect();
        b.adam_many(&mut sets, h);
        drop(sets);
        for ([p, g, m, v, tg], pol) in c.iter_mut().zip(polyaks) {
            b.adam(p, g, m, v, h);
            if let Some(tau) = pol {
                b.polyak(tg, p, tau);
            }
        }
    }
    for (i, (x, y)) in a.iter().zip(&c).enumerate() {
        for k in [0usize, 2, 3, 4] {
            assert_eq!(b.download(&x[k]), b.download(&y[k]), "adam_many member {i} buffer {k}");
        }
    }
}

/// exp of a network's new parameters recorded right after the Adam step that updates them (the
/// learned α = exp(log α) of a gradient step, which the wgpu backend records in Adam's dispatch):
/// bitwise the same ops with a flush between — for members of one Adam dispatch and of the second
/// of two (more than four networks), a prefix of a member, another buffer's exp, and an exp into
/// a buffer Adam writes (neither of the last two may join).
pub fn exp_after_adam<B: Backend>(b: &B) {
    use super::AdamSet;
    let mut rng = TestRng::new(38);
    // (sizes of the networks, which member's parameters to exp (its index; the sizes' length: a
    // buffer of no member), elements, into a member's m)
    for (sizes, of, n, into_m) in [
        (vec![300usize, 1, 5], 1usize, 1usize, false),
        (vec![300, 1, 5], 2, 3, false),
        (vec![300, 64, 1, 257, 2], 4, 2, false),
        (vec![300, 64, 1, 257, 2], 1, 64, false),
        (vec![300, 1, 5], 3, 1, false),
        (vec![300, 1, 5], 1, 1, true),
    ] {
        let init: Vec<[Vec<f32>; 4]> = sizes
            .iter()
            .map(|&k| [rng.vec(k, -1.0, 1.0), rng.vec(k, -2.0, 2.0), rng.vec(k, -0.1, 0.1), rng.vec(k, 0.0, 0.1)])
            .collect();
        let other = buffer_from(b, &rng.vec(64, -1.0, 1.0));
        let run = |alone: bool| -> Vec<Vec<f32>> {
            let mut nets: Vec<[B::Buf; 4]> = init.iter().map(|x| x.each_ref().map(|v| buffer_from(b, v))).collect();
            let mut out = buffer_from(b, &vec![3.0; 64]);
            let h = AdamStep::new(3e-3, 0.9, 0.999, 1e-8, 2);
            let mut sets: Vec<AdamSet<'_, B>> =
                nets.iter_mut().map(|[p, g, m, v]| AdamSet { p, g: &*g, m, v, polyak: None }).collect();
            b.adam_many(&mut sets, h);
            drop(sets);
            if alone {
                b.flush();
            }
            let mut all: Vec<Vec<f32>> = vec![];
            if into_m {
                let [p, _, m, _] = &mut nets[of];
                b.exp(n, p, m);
            } else {
                let src = if of < sizes.len() { &nets[of][0] } else { &other };
                b.exp(n, src, &mut out);
            }
            all.push(b.download(&out));
            all.extend(nets.iter().flat_map(|x| [&x[0], &x[2], &x[3]]).map(|t| b.download(t)));
            all
        };
        let together = run(false);
        assert_eq!(together, run(true), "sizes {sizes:?} exp of {of} ({n}) into m {into_m}: back to back differ");
    }
}

/// The twin critics' backward through their rank-one heads beside a second batch's, then the
/// hidden layer's below through exactly the data gradients the first wrote (as `nets::
/// backward_pair_beside` records them; the wgpu backend forms those gradients inside the hidden
/// layer's dispatch): bitwise the same ops with a flush between — at a small odd batch, at the
/// learner's shapes, past 256 rows, and where the hidden layer writes what the heads read or
/// reads another output gradient (neither may join).
pub fn hidden_backward_after_head<B: Backend>(b: &B) {
    use super::DataGradPair;
    let mut rng = TestRng::new(43);
    // (rows, input width, hidden widths, the case: 0 plain, 1 the hidden layer's data gradient
    // written into the heads' input, 2 the hidden layer reading another output gradient)
    for (rows, inp, hidden, case) in [
        (37usize, 9usize, [48usize, 40usize], 0u8),
        (256, 14, [256, 256], 0),
        (300, 5, [40, 48], 0),
        (37, 9, [40, 48], 1),
        (37, 9, [48, 40], 2),
    ] {
        let net = MlpLayout::with_hidden(inp, &hidden, 1);
        let (mid, head) = (net.layer(1), net.layer(2));
        let np = net.n_params();
        let [h1, h2] = hidden;
        // Per member: parameters, gradients; per batch: the hidden layer's input, the heads'
        // input, the heads' output gradient.
        let init: Vec<Vec<f32>> = [np, np, np, np]
            .into_iter()
            .chain([rows * h1, rows * h2, rows, rows * h1, rows * h2, rows].into_iter().flat_map(|n| [n, n]))
            .map(|n| rng.vec(n, -1.0, 1.0))
            .collect();
        let other = rng.vec(rows * h2, -1.0, 1.0);
        let run = |alone: bool| -> Vec<Vec<f32>> {
            // Every buffer first: an upload records what is held back.
            let mut v: Vec<B::Buf> = init.iter().map(|x| buffer_from(b, x)).collect();
            let other = buffer_from(b, &other);
            let mut outs: Vec<B::Buf> =
                [h2, h2, h1, h1, h2, h2, h1, h1].map(|w| buffer_from(b, &vec![9.0; rows * w])).into();
            let (pg, rest) = v.split_at_mut(4);
            let (params, grads) = pg.split_at_mut(2);
            let [x1a, x1b, x2a, x2b, dqa, dqb, bx1a, bx1b, bx2a, bx2b, ga, gb] = rest else { unreachable!() };
            let [d2a, d2b, d1a, d1b, e2a, e2b, e1a, e1b] = &mut outs[..] else { unreachable!() };
            let p = [&params[0], &params[1]];
            let [ga0, gb0] = grads else { unreachable!() };
            let beside = DataGradPair { dy: [&*ga, &*gb], relu_input: [&*bx2a, &*bx2b], dx: [&mut *e2a, &mut *e2b] };
            b.linear_backward_pair_beside(
                head,
                p,
                [&*x2a, &*x2b],
                [&*dqa, &*dqb],
                rows,
                [&mut *ga0, &mut *gb0],
                [&mut *d2a, &mut *d2b],
                beside,
            );
            if alone {
                b.flush();
            }
            let dy: [&B::Buf; 2] = if case == 2 { [&other, &*d2b] } else { [&*d2a, &*d2b] };
            let beside = DataGradPair { dy: [&*e2a, &*e2b], relu_input: [&*bx1a, &*bx1b], dx: [&mut *e1a, &mut *e1b] };
            let dx: [&mut B::Buf; 2] = if case == 1 { [&mut *x2a, &mut *d1b] } else { [&mut *d1a, &mut *d1b] };
            b.linear_backward_pair_beside(mid, p, [&*x1a, &*x1b], dy, rows, [&mut *ga0, &mut *gb0], dx, beside);
            let mut all: Vec<Vec<f32>> = outs.iter().map(|x| b.download(x)).collect();
            all.extend(v.iter().map(|x| b.download(x)));
            all
        };
        let together = run(false);
        assert_eq!(together, run(true), "rows {rows} in {inp} hidden {hidden:?} case {case}: back to back differ");
    }
}

/// The next gradient step's minibatch recorded right after this step's Adam (and the learned α's
/// exp), as `Learner::update` records them (the wgpu backend runs the minibatch in Adam's
/// dispatch): bitwise the same ops with a flush between — SAC-v1's networks (one Polyak target)
/// and minibatch (five sources, six outputs), SAC-v2's (two targets, the exp, seven outputs),
/// more networks than one Adam dispatch takes, the most sources and outputs a minibatch has and
/// fewer than the joined kernel binds, and a minibatch that reads what Adam writes or writes
/// what it reads (neither may join).
pub fn minibatch_after_adam<B: Backend>(b: &B) {
    use super::{AdamSet, GatherInto};
    let mut rng = TestRng::new(41);
    let (rows, cap, o, na) = (37usize, 300usize, 11usize, 3usize);
    // (network sizes, Polyak targets, exp of the last network, the minibatch's sources (of obs,
    // act, rew, next obs, term) per output (a list of (source, columns offset)), the clash: 0 none,
    // 1 a source is a network's parameters, 2 an output is a network's gradient)
    type Case = (Vec<usize>, Vec<bool>, bool, Vec<Vec<(usize, usize)>>, u8);
    let s = |f: usize| vec![(f, 0)];
    let v1: Vec<Vec<(usize, usize)>> = vec![s(0), vec![(0, 0), (1, o)], s(0), s(2), s(3), s(4)];
    let mut v2 = v1.clone();
    v2.push(s(3));
    let mut eight = v2.clone();
    eight.push(s(1));
    let cases: Vec<Case> = vec![
        (vec![300, 300, 257, 64], vec![false, false, false, true], false, v1.clone(), 0),
        (vec![300, 300, 257, 1], vec![true, true, false, false], true, v2.clone(), 0),
        (vec![300, 300, 257, 64, 1], vec![false, false, false, true, false], true, v1.clone(), 0),
        (vec![300, 1], vec![true, false], false, eight, 0),
        (vec![300, 64], vec![false, true], false, vec![s(0), s(2)], 0),
        (vec![300, 300, 257, 64], vec![false, false, false, true], false, v1.clone(), 1),
        (vec![300, 300, 257, 64], vec![false, false, false, true], false, v1, 2),
    ];
    for (sizes, polyak, exp, parts, clash) in cases {
        let init: Vec<[Vec<f32>; 5]> = sizes
            .iter()
            .map(|&k| {
                [
                    rng.vec(k, -1.0, 1.0),
                    rng.vec(k, -2.0, 2.0),
                    rng.vec(k, -0.1, 0.1),
                    rng.vec(k, 0.0, 0.1),
                    rng.vec(k, -1.0, 1.0),
                ]
            })
            .collect();
        let fields = [cap * o, cap * na, cap, cap * o, cap].map(|n| rng.vec(n, -1.0, 1.0));
        let run = |alone: bool| -> Vec<Vec<f32>> {
            // Every buffer first: an upload records what is held back.
            let mut nets: Vec<[B::Buf; 5]> = init.iter().map(|x| x.each_ref().map(|v| buffer_from(b, v))).collect();
            let src: Vec<B::Buf> = fields.iter().map(|f| buffer_from(b, f)).collect();
            let widths = [o, na, 1, o, 1];
            let stride = |p: &[(usize, usize)]| p.iter().map(|&(f, off)| off + widths[f]).max().unwrap();
            let mut outs: Vec<B::Buf> = parts.iter().map(|p| buffer_from(b, &vec![5.0; rows * stride(p)])).collect();
            let mut idx = b.alloc_idx(rows);
            let mut alpha = buffer_from(b, &[7.0]);
            let h = AdamStep::new(3e-3, 0.9, 0.999, 1e-8, 4);
            let mut sets: Vec<AdamSet<'_, B>> = nets
                .iter_mut()
                .zip(&polyak)
                .map(|([p, g, m, v, t], &pol)| AdamSet { p, g: &*g, m, v, polyak: pol.then_some((t, 0.01)) })
                .collect();
            b.adam_many(&mut sets, h);
            drop(sets);
            if exp {
                b.exp(1, &nets[sizes.len() - 1][0], &mut alpha);
            }
            if alone {
                b.flush();
            }
            let mut gathers: Vec<GatherInto<'_, B>> = outs
                .iter_mut()
                .zip(&parts)
                .map(|(dst, p)| GatherInto {
                    stride: stride(p),
                    from: p.iter().map(|&(f, off)| (&src[f], widths[f], off)).collect(),
                    dst,
                })
                .collect();
            let (first, rest) = nets.split_at_mut(1);
            if clash == 1 {
                gathers[0].from = vec![(&first[0][0], 1, 0)]; // Adam's new parameters of network 0
            }
            if clash == 2 {
                let [_, g, ..] = &mut rest[0];
                gathers[1] = GatherInto { dst: g, stride: 1, from: vec![(&src[2], 1, 0)] }; // Adam read it
            }
            b.sample_and_gather(9, 5, (cap - 3) as u32, rows, &mut idx, &mut gathers);
            drop(gathers);
            let mut all: Vec<Vec<f32>> = outs.iter().map(|x| b.download(x)).collect();
            all.push(b.download_idx(&idx).iter().map(|&i| i as f32).collect());
            all.push(b.download(&alpha));
            all.extend(nets.iter().flat_map(|x| [&x[0], &x[1], &x[2], &x[3], &x[4]]).map(|t| b.download(t)));
            all
        };
        let together = run(false);
        assert_eq!(
            together,
            run(true),
            "sizes {sizes:?} Polyak {polyak:?} exp {exp} clash {clash}: back to back differ"
        );
    }
}

/// [`Backend::sample_and_gather`] is bitwise [`Backend::sample_indices`] + the
/// [`Backend::gather_rows`] calls (several parts into one destination, one source into several).
pub fn sample_and_gather<B: Backend>(b: &B) {
    use super::GatherInto;
    let mut rng = TestRng::new(25);
    for &(rows, cap, o, na) in &[(1usize, 3usize, 2usize, 1usize), (37, 500, 11, 3), (256, 1000, 17, 6)] {
        let obs = buffer_from(b, &rng.vec(cap * o, -1.0, 1.0));
        let act = buffer_from(b, &rng.vec(cap * na, -1.0, 1.0));
        let rew = buffer_from(b, &rng.vec(cap, -1.0, 1.0));
        let bound = (cap - 1) as u32;
        let run = |fused: bool| -> Vec<Vec<f32>> {
            let (mut s, mut sa, mut r, mut s2) = (
                b.alloc(rows * o),
                buffer_from(b, &vec![4.0; rows * (o + na) + 1]),
                b.alloc(rows),
                b.alloc(rows * (o + na)),
            );
            let mut idx = b.alloc_idx(rows);
            if fused {
                let mut outs = vec![
                    GatherInto { dst: &mut s, stride: o, from: vec![(&obs, o, 0)] },
                    GatherInto { dst: &mut sa, stride: o + na, from: vec![(&obs, o, 0), (&act, na, o)] },
                    GatherInto { dst: &mut r, stride: 1, from: vec![(&rew, 1, 0)] },
                    GatherInto { dst: &mut s2, stride: o + na, from: vec![(&obs, o, 0)] },
                ];
                b.sample_and_gather(7, 3, bound, rows, &mut idx, &mut outs);
            } else {
                b.sample_indices(7, 3, bound, rows, &mut idx);
                b.gather_rows(&obs, o, &idx, rows, &mut s, o, 0);
                b.gather_rows(&obs, o, &idx, rows, &mut sa, o + na, 0);
                b.gather_rows(&act, na, &idx, rows, &mut sa, o + na, o);
                b.gather_rows(&rew, 1, &idx, rows, &mut r, 1, 0);
                b.gather_rows(&obs, o, &idx, rows, &mut s2, o + na, 0);
            }
            let mut out: Vec<Vec<f32>> = [&s, &sa, &r, &s2].iter().map(|x| b.download(x)).collect();
            out.push(b.download_idx(&idx).iter().map(|&i| i as f32).collect());
            out
        };
        assert_eq!(run(true), run(false), "sample_and_gather rows {rows}");
    }
}

/// [`Backend::sample_policy_into`] is bitwise [`Backend::fill_normal`] +
/// [`Backend::tanh_gaussian_sample`] + [`Backend::copy_cols`].
pub fn sample_policy_into<B: Backend>(b: &B) {
    use super::NoiseAt;
    let mut rng = TestRng::new(26);
    for &(rows, na, off) in &[(1usize, 1usize, 0u32), (37, 3, 111), (256, 17, 5)] {
        let head = buffer_from(b, &policy_head(&mut rng, rows, na, true));
        let noise = NoiseAt { seed: 9, stream: streams::UPDATE_NOISE, step: 4, elem_offset: off };
        let o = 5;
        let run = |fused: bool| -> Vec<Vec<f32>> {
            let (mut eps, mut a, mut lp) = (b.alloc(rows * na), b.alloc(rows * na), b.alloc(rows));
            let mut sa = buffer_from(b, &vec![2.0; rows * (o + na)]);
            if fused {
                b.sample_policy_into(rows, na, &head, noise, &mut eps, &mut a, &mut lp, (&mut sa, o + na, o));
            } else {
                b.fill_normal(9, streams::UPDATE_NOISE, 4, off, rows * na, &mut eps);
                b.tanh_gaussian_sample(rows, na, &head, &eps, &mut a, &mut lp);
                b.copy_cols(rows, na, &a, na, 0, &mut sa, o + na, o);
            }
            [&eps, &a, &lp, &sa].iter().map(|x| b.download(x)).collect()
        };
        assert_eq!(run(true), run(false), "sample_policy_into rows {rows} A {na}");
    }
}

/// [`Backend::means`] is bitwise the [`Backend::mean`] calls.
pub fn means<B: Backend>(b: &B) {
    let mut rng = TestRng::new(27);
    for n in [1usize, 255, 1000] {
        let xs: Vec<B::Buf> = (0..5).map(|_| buffer_from(b, &rng.vec(n, -2.0, 3.0))).collect();
        let list: Vec<(&B::Buf, usize)> = xs.iter().enumerate().map(|(i, x)| (x, (2 * i + 1) % 7)).collect();
        let (mut m1, mut m2) = (b.alloc(7), b.alloc(7));
        b.means(n, &list, &mut m1);
        for &(x, slot) in &list {
            b.mean(n, x, &mut m2, slot);
        }
        assert_eq!(b.download(&m1), b.download(&m2), "means n {n}");
    }
}

/// [`Backend::value_loss_grad`] is bitwise [`Backend::soft_value_target`] +
/// [`Backend::half_mse_grad`].
pub fn value_loss_grad<B: Backend>(b: &B) {
    let mut rng = TestRng::new(29);
    for n in [1usize, 37, 256, 700] {
        let v: Vec<B::Buf> = (0..4).map(|_| buffer_from(b, &rng.vec(n, -3.0, 3.0))).collect();
        let alpha = buffer_from(b, &[0.3]);
        let (mut t1, mut g1, mut m1) = (b.alloc(n), b.alloc(n), b.alloc(3));
        b.value_loss_grad(n, &v[0], (&v[1], &v[2], &v[3], &alpha), &mut t1, &mut g1, &mut m1, 2);
        let (mut t2, mut g2, mut m2) = (b.alloc(n), b.alloc(n), b.alloc(3));
        b.soft_value_target(n, &v[1], &v[2], &v[3], &alpha, &mut t2);
        b.half_mse_grad(n, &v[0], &t2, &mut g2, &mut m2, 2);
        for (x, y, what) in [(&t1, &t2, "target"), (&g1, &g2, "grad"), (&m1, &m2, "loss")] {
            assert_eq!(b.download(x), b.download(y), "value_loss_grad n {n}: {what}");
        }
        // value_and_policy_loss_grad: both losses of the same soft inputs, bitwise the two ops
        // (ties in min(q1, q2) included).
        let mut q2 = b.download(&v[2]);
        q2.iter_mut().step_by(5).zip(b.download(&v[1]).into_iter().step_by(5)).for_each(|(x, y)| *x = y);
        let v2 = buffer_from(b, &q2);
        let soft = (&v[1], &v2, &v[3], &alpha);
        let (mut t3, mut g3) = (b.alloc(n), b.alloc(n));
        let (mut p1, mut p2, mut p3, mut m3) = (b.alloc(n), b.alloc(n), b.alloc(n), b.alloc(3));
        b.value_and_policy_loss_grad(n, &v[0], soft, (&mut t3, &mut g3), (&mut p1, &mut p2, &mut p3), &mut m3, [2, 0]);
        let (mut t4, mut g4) = (b.alloc(n), b.alloc(n));
        let (mut r1, mut r2, mut r3, mut m4) = (b.alloc(n), b.alloc(n), b.alloc(n), b.alloc(3));
        b.value_loss_grad(n, &v[0], soft, &mut t4, &mut g4, &mut m4, 2);
        b.policy_loss_grad(n, &v[1], &v2, &v[3], &alpha, &mut r1, &mut r2, &mut r3, &mut m4, 0);
        let pairs = [(&t3, &t4, "target"), (&g3, &g4, "grad"), (&p1, &r1, "g_q1"), (&p2, &r2, "g_q2")];
        for (x, y, what) in pairs.into_iter().chain([(&p3, &r3, "g_logp"), (&m3, &m4, "losses")]) {
            assert_eq!(b.download(x), b.download(y), "value_and_policy_loss_grad n {n}: {what}");
        }
    }
}
