// The tanh-Gaussian policy head of the wgpu backend (see Backend::tanh_gaussian_sample/backward;
// the per-component sample and backward are tanh_gaussian.wgsl's, which mlp.wgsl's sample in a
// forward and dense.wgsl's TGB epilogue share).
// head = rows × 2A (μ | raw log σ), eps = rows × A. Arithmetic in the CPU backend's order; exp,
// tanh and softplus from math.wgsl (driver-independent, a few ulp).

// #include "tanh_gaussian.wgsl"

const WG: u32 = 64u; // @spec workgroup size
const TWO: u32 = 0u; // @spec sample_into: a second, independent sample in the same dispatch (see there)

struct PolicyParams {
    rows: u32,
    na: u32,
    _pad0: u32,
    _pad1: u32,
    // sample_into only: the noise draw and where a also goes
    seed: vec2<u32>,
    stream: vec2<u32>,
    step: u32,
    elem_offset: u32,
    sa_stride: u32,
    sa_off: u32,
// #if TWO
    // sample_into's second sample (bindings 10–14), from workgroup groups1 on
    rows2: u32,
    na2: u32,
    sa_stride2: u32,
    sa_off2: u32,
    seed2: vec2<u32>,
    stream2: vec2<u32>,
    step2: u32,
    elem_offset2: u32,
    groups1: u32,
    _pad2: u32,
// #endif
}

@group(0) @binding(0) var<uniform> p: PolicyParams;
@group(0) @binding(1) var<storage, read> head: array<f32>;
@group(0) @binding(2) var<storage, read> eps: array<f32>;
@group(0) @binding(3) var<storage, read> act: array<f32>;
@group(0) @binding(4) var<storage, read> g_a: array<f32>;
@group(0) @binding(5) var<storage, read> g_logp: array<f32>;
@group(0) @binding(6) var<storage, read_write> out_a: array<f32>;    // sample: a; backward: d_head
@group(0) @binding(7) var<storage, read_write> out_logp: array<f32>; // sample: logp
@group(0) @binding(8) var<storage, read_write> out_eps: array<f32>;  // sample_into: ε
@group(0) @binding(9) var<storage, read_write> out_sa: array<f32>;   // sample_into: a into concat(s, a)
// #if TWO
@group(0) @binding(10) var<storage, read> head2: array<f32>;
@group(0) @binding(11) var<storage, read_write> out_a2: array<f32>;
@group(0) @binding(12) var<storage, read_write> out_logp2: array<f32>;
@group(0) @binding(13) var<storage, read_write> out_eps2: array<f32>;
@group(0) @binding(14) var<storage, read_write> out_sa2: array<f32>;
// #endif

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid;
}

// One invocation per row: a = tanh(u), logp = Σ_j (−½ε² − ls − ½ln2π − 2(ln2 − u − softplus(−2u))).
@compute @workgroup_size(WG)
fn tanh_gaussian_sample(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                        @builtin(local_invocation_index) lid: u32) {
    let r = linear_id(wid, nwg, lid);
    if (r >= p.rows) {
        return;
    }
    let na = p.na;
    var lp = 0.0;
    for (var j = 0u; j < na; j = j + 1u) {
        let d = tg_sample(head[r * 2u * na + j], head[r * 2u * na + na + j], eps[r * na + j]);
        out_a[r * na + j] = d.a;
        lp = lp + d.lp;
    }
    out_logp[r] = lp;
}

// One invocation per (row, j): du = g_a·(1 − a²) + 2a·g_logp (d logp/du = 2·tanh u); dμ = du;
// d raw = (du·σ·ε − g_logp)·[LOG_STD_MIN ≤ raw ≤ LOG_STD_MAX]. Writes d_head into out_a.
@compute @workgroup_size(WG)
fn tanh_gaussian_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                          @builtin(local_invocation_index) lid: u32) {
    let k = linear_id(wid, nwg, lid);
    let na = p.na;
    if (k >= p.rows * na) {
        return;
    }
    let r = k / na;
    let j = k % na;
    let d = tg_backward(g_a[k], act[k], head[r * 2u * na + na + j], eps[k], g_logp[r]);
    out_a[r * 2u * na + j] = d.x;
    out_a[r * 2u * na + na + j] = d.y;
}

// The sample of a gradient step in one dispatch, one invocation per row: ε_j is draw_normal's
// element g = elem_offset + r·A + j (rng_fill.wgsl, same code), stored to out_eps; then exactly
// tanh_gaussian_sample; a also stored to out_sa[r·sa_stride + sa_off + j].
// With TWO, the workgroups from p.groups1 on (a 1-D grid) draw a second sample the same way, of
// its own parameters and bindings (SAC-v2's a' ~ π(·|s') beside ã ~ π(·|s);
// src/backend/wgpu/held.rs).
@compute @workgroup_size(WG)
fn sample_into(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
// #if TWO
    if (wid.x >= p.groups1) {
        sample_second((wid.x - p.groups1) * WG + lid);
        return;
    }
// #endif
    let r = linear_id(wid, nwg, lid);
    if (r >= p.rows) {
        return;
    }
    let na = p.na;
    var lp = 0.0;
    for (var j = 0u; j < na; j = j + 1u) {
        let e = tg_noise(p.seed, p.stream, p.step, p.elem_offset + r * na + j);
        out_eps[r * na + j] = e;
        let d = tg_sample(head[r * 2u * na + j], head[r * 2u * na + na + j], e);
        out_a[r * na + j] = d.a;
        out_sa[r * p.sa_stride + p.sa_off + j] = d.a;
        lp = lp + d.lp;
    }
    out_logp[r] = lp;
}

// #if TWO
// Row r of sample_into's second sample.
fn sample_second(r: u32) {
    if (r >= p.rows2) {
        return;
    }
    let na = p.na2;
    var lp = 0.0;
    for (var j = 0u; j < na; j = j + 1u) {
        let e = tg_noise(p.seed2, p.stream2, p.step2, p.elem_offset2 + r * na + j);
        out_eps2[r * na + j] = e;
        let d = tg_sample(head2[r * 2u * na + j], head2[r * 2u * na + na + j], e);
        out_a2[r * na + j] = d.a;
        out_sa2[r * p.sa_stride2 + p.sa_off2 + j] = d.a;
        lp = lp + d.lp;
    }
    out_logp2[r] = lp;
}
// #endif

