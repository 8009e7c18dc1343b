// Philox4x32-10 counter-based RNG: the WGSL twin of src/rng.rs, step by step.
//
// A library file (no entry points, no bindings): kernels pull it in with the line
//     // #include "rng.wgsl"
// which src/gpu/shaders.rs replaces by this file's text when it composes a shader.
//
// WGSL has no 64-bit integers: every 64-bit quantity (seed, stream, counter) is a vec2<u32>
// (x = low word, y = high word), exactly the little-endian split src/rng.rs uses.
//
// Bit-exactness: the block function, `rng_uniform_f32` and `rng_below` are pure integer code (plus
// one exact f32 scaling) and give the same bits as the Rust functions. `rng_normal_pair` matches
// `rng::normal_pair` to a few ulp only: it computes `fl(TAU·u2)` exactly as Rust does, but the
// logarithm, square root, sine and cosine are not correctly rounded in WGSL. So that the error does
// not depend on the driver's (loosely specified: Vulkan allows 2^-11 absolute for sin/cos and 2^-21
// absolute for log near 1) builtins, ln(u1) for u1 >= 0.5 is an atanh series and sin/cos are
// Cody-Waite reduced minimax polynomials (Cephes sinf/cosf); only log for u1 < 0.5 (3 ulp in the
// Vulkan spec) and sqrt remain builtins.

const PHILOX_M0: u32 = 0xD2511F53u;
const PHILOX_M1: u32 = 0xCD9E8D57u;
const PHILOX_W0: u32 = 0x9E3779B9u;
const PHILOX_W1: u32 = 0xBB67AE85u;

// (hi, lo) words of the 64-bit product a·b, from 16-bit halves.
fn rng_mulhilo(a: u32, b: u32) -> vec2<u32> {
    let a_lo = a & 0xFFFFu;
    let a_hi = a >> 16u;
    let b_lo = b & 0xFFFFu;
    let b_hi = b >> 16u;
    let ll = a_lo * b_lo;
    let lh = a_lo * b_hi;
    let hl = a_hi * b_lo;
    let hh = a_hi * b_hi;
    let mid = (ll >> 16u) + (lh & 0xFFFFu) + (hl & 0xFFFFu); // < 3·2^16, no overflow
    let hi = hh + (lh >> 16u) + (hl >> 16u) + (mid >> 16u);
    return vec2<u32>(hi, a * b); // u32 multiplication wraps: the low word
}

// The Philox4x32-10 block function: counter c, key k.
fn philox4x32_10(c_in: vec4<u32>, key: vec2<u32>) -> vec4<u32> {
    var c = c_in;
    var k0 = key.x;
    var k1 = key.y;
    for (var r = 0u; r < 10u; r = r + 1u) {
        if (r > 0u) {
            k0 = k0 + PHILOX_W0;
            k1 = k1 + PHILOX_W1;
        }
        let p0 = rng_mulhilo(PHILOX_M0, c.x);
        let p1 = rng_mulhilo(PHILOX_M1, c.z);
        c = vec4<u32>(p1.x ^ c.y ^ k0, p1.y, p0.x ^ c.w ^ k1, p0.y);
    }
    return c;
}

// 64-bit a + x (x a 32-bit word), wrapping.
fn rng_add64(a: vec2<u32>, x: u32) -> vec2<u32> {
    let lo = a.x + x;
    return vec2<u32>(lo, a.y + select(0u, 1u, lo < a.x));
}

// The block at (seed, stream, counter), as rng::block.
fn rng_block(seed: vec2<u32>, stream: vec2<u32>, counter: vec2<u32>) -> vec4<u32> {
    return philox4x32_10(vec4<u32>(counter.x, counter.y, stream.x, stream.y), seed);
}

// (x >> 8)·2^-24 in [0, 1): exact.
fn rng_uniform_f32(x: u32) -> f32 {
    return f32(x >> 8u) * 5.9604644775390625e-8;
}

// An index in [0, n): (x·n) >> 32, as rng::below.
fn rng_below(n: u32, x: u32) -> u32 {
    return rng_mulhilo(x, n).x;
}

// ln(u) for u = m·2^-24, m in [1, 2^24].
fn rng_ln_u24(m: u32) -> f32 {
    let u = f32(m) * 5.9604644775390625e-8;
    if (m < 0x800000u) {
        return log(u); // u < 0.5: |ln u| > 0.69, the builtin's 3-ulp bound applies
    }
    // u in [0.5, 1]: ln u = 2·atanh(s), s = (u − 1)/(u + 1) in [−1/3, 0]; u − 1 is exact.
    let s = (u - 1.0) / (u + 1.0);
    let z = s * s;
    var p = 1.0 / 17.0;
    p = p * z + 1.0 / 15.0;
    p = p * z + 1.0 / 13.0;
    p = p * z + 1.0 / 11.0;
    p = p * z + 1.0 / 9.0;
    p = p * z + 1.0 / 7.0;
    p = p * z + 1.0 / 5.0;
    p = p * z + 1.0 / 3.0;
    return 2.0 * (s + s * z * p);
}

// (cos t, sin t) for t in [0, 2π + ε): Cody-Waite reduction by π/2, Cephes minimax polynomials.
fn rng_cos_sin(t: f32) -> vec2<f32> {
    let q = floor(t * 0.63661977236758134 + 0.5); // nearest multiple of π/2; 0..4
    // π/2 = PIO2_1 + PIO2_2 + PIO2_3; q·PIO2_1 and q·PIO2_2 are exact for q <= 4.
    let r = ((t - q * 1.5703125) - q * 4.837512969970703125e-4) - q * 7.54978995489188216e-8;
    let z = r * r;
    let s = r + r * z * ((-1.9515295891e-4 * z + 8.3321608736e-3) * z - 1.6666654611e-1);
    let c = 1.0 - 0.5 * z + z * z * ((2.443315711809948e-5 * z - 1.388731625493765e-3) * z
        + 4.166664568298827e-2);
    let quadrant = u32(q) & 3u;
    if (quadrant == 0u) {
        return vec2<f32>(c, s);
    } else if (quadrant == 1u) {
        return vec2<f32>(-s, c);
    } else if (quadrant == 2u) {
        return vec2<f32>(-c, -s);
    }
    return vec2<f32>(s, -c);
}

// Two standard normals (f32 Box–Muller) from two words, as rng::normal_pair (to a few ulp).
fn rng_normal_pair(x0: u32, x1: u32) -> vec2<f32> {
    let r = sqrt(max(-2.0 * rng_ln_u24((x0 >> 8u) + 1u), 0.0));
    let t = 6.2831854820251465 * rng_uniform_f32(x1); // f32 TAU · u2, rounded as in Rust
    return r * rng_cos_sin(t);
}
