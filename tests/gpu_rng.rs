//! `shaders/rng.wgsl` reproduces `src/rng.rs`: raw Philox words, uniforms and indices bit for bit;
//! normals to a few ulp (WGSL's log/sqrt and the GPU's float ops are not correctly rounded; the
//! shader computes sin/cos and ln(u ≥ 0.5) itself to keep that error independent of the driver).
//! Skips with "SKIP: no wgpu adapter" when there is none.

use asac_gpu::gpu::context::test_context;
use asac_gpu::gpu::rng_fill::{FillKind, fill_host};
use asac_gpu::rng::{self, Philox};

/// `n` words of the sequential reader positioned at `counter`.
fn words(seed: u64, stream: u64, counter: u64, n: usize) -> Vec<u32> {
    let mut p = Philox::new(seed, stream);
    p.counter = counter;
    (0..n).map(|_| p.next_u32()).collect()
}

/// (seed, stream, counter, n): includes 64-bit carries of the counter, odd lengths, extreme keys.
const CASES: &[(u64, u64, u64, u32)] = &[
    (0, 0, 0, 64),
    (7, 3, 0, 1001),
    (u64::MAX, u64::MAX, u64::MAX - 3, 37),
    (0x0123_4567_89ab_cdef, rng::streams::MINIBATCH, 0xffff_fff0, 403),
    (42, rng::streams::UPDATE_NOISE, 1 << 40, 256),
];

#[test]
fn blocks_are_bit_identical() {
    let Some(ctx) = test_context() else { return };
    for &(seed, stream, counter, n) in CASES {
        let gpu = fill_host(ctx, FillKind::Blocks, seed, stream, counter, n).unwrap();
        assert_eq!(gpu, words(seed, stream, counter, n as usize), "seed {seed} stream {stream} counter {counter}");
    }
    // Known answers of the block function itself, through the kernel.
    let kat = fill_host(ctx, FillKind::Blocks, 0, 0, 0, 4).unwrap();
    assert_eq!(kat, [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]);
}

#[test]
fn uniforms_and_indices_are_bit_identical() {
    let Some(ctx) = test_context() else { return };
    for &(seed, stream, counter, n) in CASES {
        let w = words(seed, stream, counter, n as usize);
        let gpu = fill_host(ctx, FillKind::Uniform, seed, stream, counter, n).unwrap();
        for (i, (&g, &x)) in gpu.iter().zip(&w).enumerate() {
            assert_eq!(g, rng::uniform_f32(x).to_bits(), "uniform word {i}");
        }
        for bound in [1u32, 7, 256, 1_000_000, u32::MAX] {
            let gpu = fill_host(ctx, FillKind::Below(bound), seed, stream, counter, n).unwrap();
            let cpu: Vec<u32> = w.iter().map(|&x| rng::below(bound, x)).collect();
            assert_eq!(gpu, cpu, "below {bound}");
        }
    }
}

fn ulp(x: f32) -> f32 {
    let a = x.abs().max(f32::MIN_POSITIVE);
    f32::from_bits(a.to_bits() + 1) - a
}

#[test]
fn normals_agree_to_a_few_ulp() {
    let Some(ctx) = test_context() else { return };
    let (mut worst_ulps, mut worst_abs) = (0.0f32, 0.0f32);
    let mut inputs: Vec<(u64, u64, u64, u32)> = CASES.to_vec();
    inputs.push((9, 9, 0, 40_000));
    for (seed, stream, counter, n) in inputs {
        let n = n & !1; // pairs
        let w = words(seed, stream, counter, n as usize);
        let gpu = fill_host(ctx, FillKind::Normal, seed, stream, counter, n).unwrap();
        for i in (0..n as usize).step_by(2) {
            let (z0, z1) = rng::normal_pair(w[i], w[i + 1]);
            let r = (z0 * z0 + z1 * z1).sqrt();
            for (j, z) in [(i, z0), (i + 1, z1)] {
                let g = f32::from_bits(gpu[j]);
                let err = (g - z).abs();
                // Relative to the radius: sin/cos errors are absolute, so a component near zero
                // carries an error of a few ulp of r, not of itself.
                let ulps = err / ulp(r.max(z.abs()));
                worst_ulps = worst_ulps.max(ulps);
                worst_abs = worst_abs.max(err);
                assert!(ulps <= 8.0, "normal {j}: gpu {g} cpu {z} (r {r}): {ulps} ulp of r");
            }
        }
    }
    println!("normals: worst error {worst_ulps} ulp of the radius, {worst_abs:e} absolute");
}
