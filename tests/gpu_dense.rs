//! `shaders/dense.wgsl`: the naive and the tiled kernel agree with an f64 loop on random shapes
//! (non-multiples of the tiles included) for the three layouts a layer needs (forward,
//! data gradient, weight gradient), with bias, ReLU, offsets and accumulation.
//! Error metric: |gpu − ref| ≤ 1e-5 · (Σ_k |A·B| + |bias| + |beta·C|), the natural scale of a
//! float32 dot product (elementwise relative error is unbounded under cancellation).
//! Skips with "SKIP: no wgpu adapter" when there is none.

use asac_gpu::gpu::context::test_context;
use asac_gpu::gpu::dense::{
    Activation, DenseKernel, Gemm, KGROUP_TILE, KR, Layouts, SPLIT_THIN_TILE, THIN_KGROUP_TILE, THIN_TILE, Tiling,
    dense_host, k_ranges,
};
use asac_gpu::rng::Philox;

fn rand_vec(p: &mut Philox, n: usize) -> Vec<f32> {
    (0..n).map(|_| p.uniform_f32() * 2.0 - 1.0).collect()
}

/// The scale Σ_k |A(m,k)·B(n,k)| + |bias| + |beta·C0| of every output.
fn scales(g: &Gemm, a: &[f32], b: &[f32], bias: &[f32], c0: &[f32]) -> Vec<f32> {
    let mut s = vec![0.0f32; c0.len()];
    let abs = |v: &[f32]| v.iter().map(|x| x.abs()).collect::<Vec<_>>();
    let mut g2 = *g;
    g2.beta = g.beta.abs();
    g2.alpha = g.alpha.abs();
    let mut c = abs(c0);
    g2.flags &= !4; // the mask only zeroes outputs
    g2.reference(Activation::Identity, &abs(a), &abs(b), &abs(bias), &[], &mut c);
    s.copy_from_slice(&c);
    s
}

fn check(label: &str, g: Gemm, act: Activation, kernels: &[(DenseKernel, Layouts)], p: &mut Philox) -> f32 {
    let Some(ctx) = test_context() else {
        return 0.0;
    };
    let (ea, eb, ec, _) = g.extents();
    let a = rand_vec(p, ea as usize + 3);
    let b = rand_vec(p, eb as usize + 1);
    let bias = rand_vec(p, g.bias_off as usize + g.n as usize + 2);
    let c0 = rand_vec(p, ec as usize + 5);
    // A mask input laid out like C at mask_off: about half of it <= 0.
    let mask = if g.has_mask() { rand_vec(p, g.mask_off as usize + c0.len()) } else { vec![] };
    let mut want = c0.clone();
    g.reference(act, &a, &b, &bias, &mask, &mut want);
    let scale = scales(&g, &a, &b, &bias, &c0);
    let mut worst = 0.0f32;
    for &(kernel, layouts) in kernels {
        let got = dense_host(ctx, kernel, layouts, act, g, &a, &b, &bias, &mask, &c0).unwrap();
        assert_eq!(got.len(), want.len());
        for i in 0..got.len() {
            let err = (got[i] - want[i]).abs();
            let rel = err / scale[i].max(1e-30);
            worst = worst.max(if err == 0.0 { 0.0 } else { rel });
            assert!(
                err <= 1e-5 * scale[i] || err == 0.0,
                "{label} {kernel:?} {layouts:?} {act:?}: element {i}: gpu {} ref {} (scale {})",
                got[i],
                want[i],
                scale[i]
            );
        }
    }
    worst
}

const TILINGS: &[Tiling] = &[
    Tiling { bm: 64, bn: 64, bk: 16, tm: 4, tn: 4, kg: 1 },
    Tiling { bm: 32, bn: 32, bk: 8, tm: 2, tn: 4, kg: 1 },
    Tiling { bm: 16, bn: 16, bk: 16, tm: 1, tn: 1, kg: 1 },
    Tiling { bm: 16, bn: 16, bk: 64, tm: 1, tn: 1, kg: 1 },
    THIN_TILE,
    Tiling { bm: 16, bn: 32, bk: 16, tm: 1, tn: 4, kg: 1 },
    Tiling { bm: 32, bn: 32, bk: 16, tm: 2, tn: 2, kg: 1 },
    Tiling { bm: 128, bn: 64, bk: 8, tm: 8, tn: 4, kg: 1 },
    // Deep k tiles: eight and sixteen staged elements per invocation (two and four vec4).
    Tiling { bm: 32, bn: 64, bk: 32, tm: 2, tn: 4, kg: 1 },
    Tiling { bm: 16, bn: 64, bk: 64, tm: 1, tn: 4, kg: 1 },
    // Register rows / columns strided, one load each (not `adjacent_rows` / `adjacent_cols`, which
    // the others at tm ≥ 2 / tn = 4 are).
    Tiling { bm: 48, bn: 32, bk: 16, tm: 6, tn: 4, kg: 1 },
    Tiling { bm: 48, bn: 32, bk: 16, tm: 3, tn: 2, kg: 1 },
    // Warps TX-major (not `warp_tiles`: 4 invocations wide; 2 high).
    Tiling { bm: 16, bn: 16, bk: 16, tm: 4, tn: 4, kg: 1 },
    Tiling { bm: 16, bn: 64, bk: 8, tm: 8, tn: 4, kg: 1 },
];

/// Tilings where every layout of `Layouts::ALL` applies (`adjacent_rows`, `adjacent_cols`,
/// `warp_tiles`), run a second time with none of them: the kernel of before session 8.
const TILINGS_ALL_OFF: &[Tiling] = &[
    Tiling { bm: 64, bn: 64, bk: 16, tm: 4, tn: 4, kg: 1 },
    Tiling { bm: 32, bn: 64, bk: 32, tm: 2, tn: 4, kg: 1 },
    Tiling { bm: 128, bn: 64, bk: 8, tm: 8, tn: 4, kg: 1 },
];

/// k-split products (two passes, a different summation order: checked against the f64 loop
/// like the others): the backend's two tilings for them, and a third with ragged ranges.
const SPLITS: &[(Tiling, u32)] = &[
    (Tiling { bm: 64, bn: 64, bk: 16, tm: 4, tn: 4, kg: 1 }, 3),
    (SPLIT_THIN_TILE, 2),
    (Tiling { bm: 16, bn: 32, bk: 16, tm: 1, tn: 4, kg: 1 }, 5),
];

fn kernels() -> Vec<(DenseKernel, Layouts)> {
    let mut v = vec![(DenseKernel::Naive, Layouts::ALL)];
    v.extend(TILINGS.iter().map(|&t| (DenseKernel::Tiled(t), Layouts::ALL)));
    v.extend(TILINGS_ALL_OFF.iter().map(|&t| (DenseKernel::Tiled(t), Layouts::NONE)));
    v.extend(SPLITS.iter().map(|&(t, r)| (DenseKernel::Split(t, r), Layouts::DEFAULT)));
    v
}

/// (batch, in, out)
const SHAPES: &[(u32, u32, u32)] =
    &[(1, 1, 1), (3, 7, 5), (17, 65, 33), (64, 16, 64), (65, 17, 63), (130, 200, 70), (5, 11, 300), (256, 24, 6)];

#[test]
fn forward_with_bias_and_relu() {
    let mut p = Philox::new(11, 0);
    let mut worst = 0.0f32;
    for &(batch, inp, out) in SHAPES {
        for act in [Activation::Identity, Activation::Relu] {
            let g = Gemm::forward(batch, inp, out).bias(0);
            worst = worst.max(check(&format!("forward {batch}x{inp}->{out}"), g, act, &kernels(), &mut p));
        }
    }
    println!("forward: worst error {worst:e} of the dot-product scale");
}

#[test]
fn data_and_weight_gradients() {
    let mut p = Philox::new(12, 0);
    let mut worst = 0.0f32;
    for &(batch, inp, out) in SHAPES {
        let g = Gemm::data_grad(batch, inp, out).relu_mask(0);
        worst = worst.max(check(
            &format!("data_grad masked {batch}x{inp}->{out}"),
            g,
            Activation::Identity,
            &kernels(),
            &mut p,
        ));
        let g = Gemm::data_grad(batch, inp, out);
        worst =
            worst.max(check(&format!("data_grad {batch}x{inp}->{out}"), g, Activation::Identity, &kernels(), &mut p));
        // Mean over the batch folded into alpha, accumulated into an existing gradient.
        let g = Gemm::weight_grad(batch, inp, out).alpha(1.0 / batch as f32).accumulate(1.0);
        worst =
            worst.max(check(&format!("weight_grad {batch}x{inp}->{out}"), g, Activation::Identity, &kernels(), &mut p));
    }
    println!("gradients: worst error {worst:e} of the dot-product scale");
}

/// The fused bias gradient: a weight gradient with the virtual ones column writes `Σ_rows dy` at
/// `ones_off + o`, bitwise the same from the naive and every tiled kernel (a·1 = a, k in order),
/// and leaves dW as without it (a k-split product too, which sums in its own order: `check`
/// holds it to the f64 loop).
#[test]
fn weight_gradient_with_ones_column() {
    let Some(ctx) = test_context() else {
        return;
    };
    let mut p = Philox::new(13, 0);
    for &(batch, inp, out) in SHAPES {
        let (offset, bias_off) = (3u32, 3 + inp * out);
        let plain = Gemm::weight_grad(batch, inp, out).offsets(0, 0, offset);
        let fused = plain.ones_column(bias_off);
        check(&format!("weight_grad+bias {batch}x{inp}->{out}"), fused, Activation::Identity, &kernels(), &mut p);
        let (ea, eb, _, _) = fused.extents();
        let dy = rand_vec(&mut p, ea as usize);
        let x = rand_vec(&mut p, eb as usize);
        let c0 = vec![0.0f32; (bias_off + out + 2) as usize];
        let mut first: Option<Vec<f32>> = None;
        for (kernel, layouts) in kernels() {
            let got = dense_host(ctx, kernel, layouts, Activation::Identity, fused, &dy, &x, &[], &[], &c0).unwrap();
            let alone = dense_host(ctx, kernel, layouts, Activation::Identity, plain, &dy, &x, &[], &[], &c0).unwrap();
            assert_eq!(got[..bias_off as usize], alone[..bias_off as usize], "{kernel:?}: dW changed");
            if matches!(kernel, DenseKernel::Split(..)) {
                continue;
            }
            // Column sums in row order, as reduce.wgsl's col_sum and the CPU backend do.
            for o in 0..out as usize {
                let mut s = 0.0f32;
                for r in 0..batch as usize {
                    s += dy[r * out as usize + o];
                }
                assert_eq!(got[bias_off as usize + o], s, "{kernel:?} {batch}x{inp}->{out}: db[{o}]");
            }
            assert_eq!(&got[(bias_off + out) as usize..], &c0[(bias_off + out) as usize..]);
            match &first {
                None => first = Some(got),
                Some(f) => assert_eq!(f, &got, "{kernel:?} differs from the naive kernel"),
            }
        }
    }
}

#[test]
fn offsets_and_strided_views() {
    let mut p = Philox::new(13, 0);
    // Operands at element offsets inside bigger buffers (flat parameter buffers), bias after W.
    let (batch, inp, out) = (37u32, 29u32, 45u32);
    let g = Gemm::forward(batch, inp, out).offsets(5, 11, 3).bias(11 + out * inp);
    check("forward with offsets", g, Activation::Relu, &kernels(), &mut p);
    // Output written transposed (column-major C), accumulate with beta = 0.5.
    let g = Gemm::plain(19, 23, 31, (31, 1), (31, 1), (1, 19)).accumulate(0.5);
    check("transposed output", g, Activation::Identity, &kernels(), &mut p);
    // Both operands m/n-contiguous (the tiled kernel's non-k-fastest loads).
    let g = Gemm::plain(33, 21, 40, (1, 33), (1, 21), (21, 1));
    check("mn-contiguous", g, Activation::Identity, &kernels(), &mut p);
}

#[test]
fn naive_and_tiled_agree_closely() {
    let Some(ctx) = test_context() else { return };
    let mut p = Philox::new(14, 0);
    let (batch, inp, out) = (100u32, 96u32, 80u32);
    let g = Gemm::forward(batch, inp, out).bias(0);
    let a = rand_vec(&mut p, (batch * inp) as usize);
    let b = rand_vec(&mut p, (out * inp) as usize);
    let bias = rand_vec(&mut p, out as usize);
    let c0 = vec![0.0; (batch * out) as usize];
    let run = |kernel| dense_host(ctx, kernel, Layouts::ALL, Activation::Relu, g, &a, &b, &bias, &[], &c0).unwrap();
    let naive = run(DenseKernel::Naive);
    let tiled = run(DenseKernel::Tiled(Tiling::default()));
    let worst = naive.iter().zip(&tiled).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-5, "naive vs tiled differ by {worst}");
    println!("naive vs tiled: max |difference| {worst:e}");
}

#[test]
fn bad_shapes_are_clear_errors() {
    let Some(ctx) = test_context() else { return };
    let g = Gemm::forward(4, 4, 4);
    let run = |kernel, a: &[f32]| {
        dense_host(ctx, kernel, Layouts::ALL, Activation::Identity, g, a, &[0.0; 16], &[], &[], &[0.0; 16])
    };
    let err = run(DenseKernel::Naive, &[0.0; 15]);
    assert!(err.unwrap_err().to_string().contains("needs 16 f32 elements"));
    let t = Tiling { bm: 64, bn: 64, bk: 16, tm: 3, tn: 4, kg: 1 };
    assert!(run(DenseKernel::Tiled(t), &[0.0; 16]).is_err());
}

/// A layout never changes a value (ARCHITECTURE.md): at the tilings where every layout applies,
/// the product with `Layouts::ALL`, with the padding off alone (the only way to reach `TPAD` 0;
/// the register-tile layouts off alone are the strided and TX-major tilings above) and with none
/// is bitwise the same, in the three layouts a layer needs (forward with bias and ReLU, masked data
/// gradient, accumulated weight gradient) and at shapes that are not multiples of the tiles.
/// (Few variants: each is a pipeline compile, ≈ 1 s on lavapipe.)
#[test]
fn layouts_never_change_a_value() {
    let Some(ctx) = test_context() else { return };
    let mut p = Philox::new(15, 0);
    let variants = [Layouts { pad: false, ..Layouts::ALL }, Layouts::NONE];
    for &(batch, inp, out) in &[(65u32, 17u32, 63u32), (130, 200, 70)] {
        let gemms = [
            (Gemm::forward(batch, inp, out).bias(0), Activation::Relu),
            (Gemm::data_grad(batch, inp, out).relu_mask(0), Activation::Identity),
            (Gemm::weight_grad(batch, inp, out).alpha(0.5).accumulate(1.0), Activation::Identity),
        ];
        for (g, act) in gemms {
            let (ea, eb, ec, _) = g.extents();
            let a = rand_vec(&mut p, ea as usize);
            let b = rand_vec(&mut p, eb as usize);
            let bias = if g.has_bias() { rand_vec(&mut p, out as usize) } else { vec![] };
            let mask = if g.has_mask() { rand_vec(&mut p, ec as usize) } else { vec![] };
            let c0 = rand_vec(&mut p, ec as usize);
            for &t in TILINGS_ALL_OFF {
                let run = |l| dense_host(ctx, DenseKernel::Tiled(t), l, act, g, &a, &b, &bias, &mask, &c0).unwrap();
                let want = run(Layouts::ALL);
                for l in variants {
                    assert!(run(l) == want, "{t:?} {g:?}: {l:?} differs from Layouts::ALL");
                }
            }
        }
    }
}

/// The ranged order (`Gemm::ranged`, the backward products with `WgpuOptions::kgroups`): every
/// kernel — naive, each tiling one range after another, and the k-group tilings (one group of
/// invocations per range, all at once) — gives the same bits, within the f64 loop's tolerance;
/// the fused bias gradient is bitwise the ranged column sum done here (so the ranges are really
/// applied: at k ≥ 64 it differs from the row-order sum); and below `KR_MIN_K` the ranged product
/// is bitwise the plain one.
#[test]
fn ranged_products_agree_bitwise() {
    let Some(ctx) = test_context() else { return };
    // (The k-group form of a smaller output tile, 8 × 16 with 2 × 4 per invocation, too.)
    let small_groups = Tiling { bm: 8, bn: 16, bk: 8, tm: 2, tn: 4, kg: KR };
    let forms = [KGROUP_TILE, THIN_KGROUP_TILE, small_groups];
    if forms.iter().any(|t| t.check(&ctx.limits).is_err()) {
        eprintln!("SKIP: the k-group tilings do not fit this device's workgroup limits");
        return;
    }
    let mut kernels = vec![(DenseKernel::Naive, Layouts::ALL)];
    kernels.extend(TILINGS.iter().map(|&t| (DenseKernel::Tiled(t), Layouts::ALL)));
    kernels.push((DenseKernel::Tiled(TILINGS_ALL_OFF[0]), Layouts::NONE));
    for t in forms {
        kernels.extend([Layouts::ALL, Layouts::DEFAULT, Layouts::NONE].map(|l| (DenseKernel::Tiled(t), l)));
    }
    let mut p = Philox::new(16, 0);
    let mut differs = false;
    for &(batch, inp, out) in &[(256u32, 24u32, 70u32), (130, 33, 64), (65, 17, 63), (100, 64, 96), (63, 9, 200)] {
        let (offset, bias_off) = (3u32, 3 + inp * out);
        let gemms = [
            Gemm::data_grad(batch, inp, out).relu_mask(0).ranged(),
            Gemm::weight_grad(batch, inp, out).alpha(0.5).accumulate(1.0).ranged(),
            Gemm::weight_grad(batch, inp, out).offsets(0, 0, offset).ones_column(bias_off).ranged(),
        ];
        for g in gemms {
            let label = format!("ranged {batch}x{inp}->{out} k={}", g.k);
            check(&label, g, Activation::Identity, &kernels, &mut p);
            let (ea, eb, ec, _) = g.extents();
            let a = rand_vec(&mut p, ea as usize);
            let b = rand_vec(&mut p, eb as usize);
            let mask = if g.has_mask() { rand_vec(&mut p, ec as usize) } else { vec![] };
            let c0 = if g.has_ones() { vec![0.0; (bias_off + out) as usize] } else { rand_vec(&mut p, ec as usize) };
            let run = |(kernel, l): (DenseKernel, Layouts), g: Gemm| {
                dense_host(ctx, kernel, l, Activation::Identity, g, &a, &b, &[], &mask, &c0).unwrap()
            };
            let want = run(kernels[0], g);
            for &k in &kernels[1..] {
                assert!(run(k, g) == want, "{label}: {k:?} differs from the naive kernel");
            }
            let mut plain = g;
            plain.flags &= !64;
            if g.k < 64 {
                assert!(run(kernels[0], plain) == want, "{label}: below KR_MIN_K the order is k order");
            }
            if g.has_ones() {
                for o in 0..out as usize {
                    let col = |r: u32| a[r as usize * out as usize + o];
                    let mut total = 0.0f32;
                    for (i, range) in k_ranges(batch, true).into_iter().enumerate() {
                        let s = range.fold(0.0f32, |s, r| s + col(r));
                        total = if i == 0 { s } else { total + s };
                    }
                    let rows = (0..batch).fold(0.0f32, |s, r| s + col(r));
                    differs |= total != rows;
                    assert_eq!(want[(bias_off as usize) + o], total, "{label}: db[{o}] is not the ranged sum");
                }
            }
        }
    }
    assert!(differs, "the ranged column sums never differed from the row-order ones: are the ranges applied?");
}
