// The tanh-Gaussian policy's per-component sample and backward (a library: no entry points, no
// bindings; `// #include "tanh_gaussian.wgsl"`): the one place their GPU arithmetic is written,
// shared by policy.wgsl's kernels and by the dispatches they join (mlp.wgsl's forward that
// draws the sample from the head it computes, `SAMPLE`; dense.wgsl's summed action gradient with
// the backward in its epilogue, `TGB`), so every path produces the same bits. The CPU twins are
// `tanh_gaussian_sample` / `tanh_gaussian_backward` in src/backend/cpu.rs (exp, tanh and
// softplus from math.wgsl: driver-independent, a few ulp).

// #include "math.wgsl"
// #include "rng.wgsl"

const LOG_STD_MIN: f32 = -20.0;
const LOG_STD_MAX: f32 = 2.0;
const HALF_LN_2PI: f32 = 0.9189385;
const LN_2: f32 = 0.6931471805599453;

// ε = element g of the standard-normal stream (seed, stream) at `step`: draw_normal's element g
// (rng_fill.wgsl, the same code).
fn tg_noise(seed: vec2<u32>, stream: vec2<u32>, step: u32, g: u32) -> f32 {
    let w = rng_block(seed, stream, vec2<u32>(g >> 2u, step));
    let q = (g >> 1u) & 1u;
    let z = rng_normal_pair(w[2u * q], w[2u * q + 1u]);
    return select(z.y, z.x, (g & 1u) == 0u);
}

// One action component: a = tanh(u), u = μ + σ·ε with σ = exp(clamp(raw)), and its term of the
// row's log π: −½ε² − ls − ½ln2π − 2(ln2 − u − softplus(−2u)).
struct TgDraw {
    a: f32,
    lp: f32,
}

fn tg_sample(mu: f32, raw: f32, e: f32) -> TgDraw {
    let ls = clamp(raw, LOG_STD_MIN, LOG_STD_MAX);
    let u = mu + m_exp(ls) * e;
    return TgDraw(m_tanh(u), (((-0.5 * e) * e - ls) - HALF_LN_2PI) - 2.0 * ((LN_2 - u) - m_softplus(-2.0 * u)));
}

// One action component's backward, from g_a = ∂L/∂a, the sampled a, the raw log σ, ε and the
// row's g_logp = ∂L/∂log π: du = g_a·(1 − a²) + 2a·g_logp (d logp/du = 2·tanh u); (dμ, d raw) =
// (du, (du·σ·ε − g_logp)·[LOG_STD_MIN ≤ raw ≤ LOG_STD_MAX]).
fn tg_backward(ga: f32, av: f32, raw: f32, e: f32, gl: f32) -> vec2<f32> {
    let ls = clamp(raw, LOG_STD_MIN, LOG_STD_MAX);
    let du = ga * (1.0 - av * av) + (2.0 * av) * gl;
    var dr = 0.0;
    if (raw >= LOG_STD_MIN && raw <= LOG_STD_MAX) {
        dr = ((du * m_exp(ls)) * e) - gl;
    }
    return vec2<f32>(du, dr);
}
