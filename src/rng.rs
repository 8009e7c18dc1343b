//! Counter-based random numbers: Philox4x32-10 keyed by (seed, stream, counter).
//!
//! Every random draw in asac-gpu (reset noise, warm-up actions, minibatch indices, policy noise)
//! is a pure function of `(seed, stream, counter)`, so the CPU and WGSL sides draw the same numbers
//! and a resumed run continues the same sequence from its saved counters.
//!
//! ## The exact algorithm (the WGSL twin in `shaders/rng.wgsl` follows it step by step)
//!
//! * Block function: Philox4x32 with 10 rounds (Salmon et al., SC'11; Random123's `philox4x32_10`).
//!   - key  `k = [seed_lo, seed_hi]` (the 64-bit seed split into little-endian 32-bit words),
//!   - counter `c = [ctr_lo, ctr_hi, stream_lo, stream_hi]`,
//!   - round: `(hi0, lo0) = mulhilo(0xD2511F53, c0)`, `(hi1, lo1) = mulhilo(0xCD9E8D57, c2)`,
//!     `c = [hi1 ^ c1 ^ k0, lo1, hi0 ^ c3 ^ k1, lo0]`; between rounds `k0 += 0x9E3779B9`,
//!     `k1 += 0xBB67AE85` (wrapping). Ten rounds; the output is the four words of `c`.
//! * One block gives four `u32` words. [`Philox::next_u32`] hands them out in order and moves to
//!   `ctr + 1` when the four are used.
//! * `uniform_f32(x) = (x >> 8) · 2⁻²⁴` ∈ [0, 1) — exact in both languages.
//! * `uniform_f64(a, b) = ((a << 32 | b) >> 11) · 2⁻⁵³` ∈ [0, 1), from two consecutive words.
//! * `below(n, x) = (x as u64 · n) >> 32` — an index in [0, n) (Lemire's multiply-shift, without the
//!   rejection step: the bias is < n/2³², i.e. < 2.4e-4 for a 1e6 replay buffer).
//! * `normal_pair(x0, x1)` (Box–Muller, f32): `u1 = ((x0 >> 8) + 1) · 2⁻²⁴` ∈ (0, 1],
//!   `u2 = (x1 >> 8) · 2⁻²⁴`, `r = sqrt(−2 ln u1)`, `θ = 2π u2`, `(r cos θ, r sin θ)`.
//!   The integer and uniform steps are bit-identical across CPU and GPU; `ln`, `sqrt`, `cos` and
//!   `sin` are not correctly rounded in WGSL, so GPU normals agree with these to a few ulp.
//! * `normal_f64(x0..x3)`: Box–Muller in f64 from two `uniform_f64` draws (CPU-only: reset noise).

/// The 64-bit streams in use. Each consumer of randomness owns one stream (or a range of them),
/// so adding draws to one consumer never shifts another's.
pub mod streams {
    /// Env `i`'s reset noise uses stream `ENV_RESET + i`.
    pub const ENV_RESET: u64 = 0x1000_0000;
    /// Evaluation env `i`'s reset noise.
    pub const EVAL_RESET: u64 = 0x2000_0000;
    /// Uniform warm-up actions.
    pub const WARMUP_ACTIONS: u64 = 0x3000_0000;
    /// Exploration noise of the acting policy.
    pub const ACT_NOISE: u64 = 0x3000_0001;
    /// Minibatch indices.
    pub const MINIBATCH: u64 = 0x4000_0000;
    /// Reparameterisation noise inside the gradient step.
    pub const UPDATE_NOISE: u64 = 0x4000_0001;
    /// Network initialisation (network `j` uses `INIT + j`).
    pub const INIT: u64 = 0x5000_0000;
}

const M0: u32 = 0xD251_1F53;
const M1: u32 = 0xCD9E_8D57;
const W0: u32 = 0x9E37_79B9;
const W1: u32 = 0xBB67_AE85;

#[inline(always)]
fn mulhilo(a: u32, b: u32) -> (u32, u32) {
    let p = a as u64 * b as u64;
    ((p >> 32) as u32, p as u32)
}

/// The Philox4x32-10 block function.
#[inline]
pub fn philox4x32_10(mut c: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let (mut k0, mut k1) = (key[0], key[1]);
    for r in 0..10 {
        if r > 0 {
            k0 = k0.wrapping_add(W0);
            k1 = k1.wrapping_add(W1);
        }
        let (hi0, lo0) = mulhilo(M0, c[0]);
        let (hi1, lo1) = mulhilo(M1, c[2]);
        c = [hi1 ^ c[1] ^ k0, lo1, hi0 ^ c[3] ^ k1, lo0];
    }
    c
}

/// The block at `(seed, stream, counter)`.
#[inline]
pub fn block(seed: u64, stream: u64, counter: u64) -> [u32; 4] {
    philox4x32_10(
        [counter as u32, (counter >> 32) as u32, stream as u32, (stream >> 32) as u32],
        [seed as u32, (seed >> 32) as u32],
    )
}

/// `(x >> 8) · 2⁻²⁴` ∈ [0, 1).
#[inline]
pub fn uniform_f32(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// `((a << 32 | b) >> 11) · 2⁻⁵³` ∈ [0, 1).
#[inline]
pub fn uniform_f64(a: u32, b: u32) -> f64 {
    ((((a as u64) << 32) | b as u64) >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

/// An index in `[0, n)` from one word.
#[inline]
pub fn below(n: u32, x: u32) -> u32 {
    ((x as u64 * n as u64) >> 32) as u32
}

/// Two standard normals (f32 Box–Muller) from two words.
#[inline]
pub fn normal_pair(x0: u32, x1: u32) -> (f32, f32) {
    let u1 = ((x0 >> 8) + 1) as f32 * (1.0 / 16_777_216.0);
    let u2 = uniform_f32(x1);
    let r = (-2.0 * u1.ln()).sqrt();
    let t = std::f32::consts::TAU * u2;
    (r * t.cos(), r * t.sin())
}

/// A sequential reader over one `(seed, stream)`: blocks at counters `counter, counter + 1, …`.
/// Its whole state is `(seed, stream, counter, used)`, saved in checkpoints.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Philox {
    pub seed: u64,
    pub stream: u64,
    /// The counter of the next block to draw.
    pub counter: u64,
    /// Words of the current block already handed out (0..=4; 4 means "draw a new block").
    used: u8,
    buf: [u32; 4],
}

impl Philox {
    pub fn new(seed: u64, stream: u64) -> Self {
        Self { seed, stream, counter: 0, used: 4, buf: [0; 4] }
    }

    pub fn next_u32(&mut self) -> u32 {
        if self.used == 4 {
            self.buf = block(self.seed, self.stream, self.counter);
            self.counter = self.counter.wrapping_add(1);
            self.used = 0;
        }
        let x = self.buf[self.used as usize];
        self.used += 1;
        x
    }

    /// Uniform in [0, 1), f32.
    pub fn uniform_f32(&mut self) -> f32 {
        uniform_f32(self.next_u32())
    }

    /// Uniform in [0, 1), f64 (two words).
    pub fn uniform_f64(&mut self) -> f64 {
        let a = self.next_u32();
        let b = self.next_u32();
        uniform_f64(a, b)
    }

    /// Uniform in [lo, hi) as NumPy writes it: `lo + (hi − lo)·u`.
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform_f64()
    }

    /// A standard normal in f64 (Box–Muller from two f64 uniforms; the sine half is discarded so
    /// that every draw consumes exactly four words).
    pub fn normal_f64(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform_f64(); // (0, 1]
        let u2 = self.uniform_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known-answer vectors of Random123's kat_vectors for philox4x32_10.
    #[test]
    fn philox_known_answers() {
        assert_eq!(philox4x32_10([0; 4], [0; 2]), [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]);
        assert_eq!(philox4x32_10([u32::MAX; 4], [u32::MAX; 2]), [0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd]);
        assert_eq!(
            philox4x32_10([0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344], [0xa4093822, 0x299f31d0]),
            [0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1]
        );
    }

    #[test]
    fn sequential_reader_matches_blocks() {
        let mut p = Philox::new(7, 3);
        let b0 = block(7, 3, 0);
        let b1 = block(7, 3, 1);
        let got: Vec<u32> = (0..8).map(|_| p.next_u32()).collect();
        assert_eq!(&got[..4], &b0);
        assert_eq!(&got[4..], &b1);
        assert_eq!(p.counter, 2);
    }

    #[test]
    fn uniform_ranges_and_moments() {
        let mut p = Philox::new(1, 2);
        let n = 200_000;
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let u = p.uniform_f32();
            assert!((0.0..1.0).contains(&u));
            let z = p.normal_f64();
            assert!(z.is_finite());
            s += z;
            s2 += z * z;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
        assert_eq!(uniform_f32(u32::MAX), 1.0 - 2f32.powi(-24));
        assert_eq!(uniform_f64(u32::MAX, u32::MAX), 1.0 - 2f64.powi(-53));
        assert_eq!(below(10, u32::MAX), 9);
        assert_eq!(below(10, 0), 0);
        // Smallest u1 = 2⁻²⁴ gives the largest radius, sqrt(48 ln 2) ≈ 5.768; u2 = 0 gives θ = 0.
        let (a, b) = normal_pair(0, 0);
        assert!((a - 5.768).abs() < 1e-3 && b == 0.0, "{a} {b}");
    }
}
