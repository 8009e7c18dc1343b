// Adam on up to four flat parameter buffers in ONE dispatch (every network of a gradient step),
// each optionally followed by its Polyak target update. Member j owns the workgroups
// [members[j].x, members[j + 1].x) of the linear grid (each member's range starts on a workgroup
// boundary, so a workgroup never straddles two members) and elements i < members[j].y.
// Per element, exactly elementwise.wgsl's `adam` and `polyak` (same expressions, same order), so
// results are bitwise those two kernels':
//   m ← β₁·m + (1−β₁)·g;  v ← β₂·v + ((1−β₂)·g)·g;  p ← p − step_size·(m / (√v / √(1−β₂ᵗ) + ε))
//   target ← τ·p + (1−τ)·target   (members[j].z = 1)
// Bindings of member j: g at 1 + 5j (read), p, m, v, target at 2 + 5j … 5 + 5j (read-write);
// the target's only where `Tj` is set (a dispatch joined by the minibatch binds only what it uses).
//
// With GATHER, the next gradient step's minibatch (minibatch.wgsl, bindings from 22) runs in the
// workgroups from gfirst on: independent of Adam (src/backend/wgpu/held.rs), so the step's first
// link needs no dispatch of its own. Its parameters follow Adam's in the uniform block.

const WG: u32 = 256u; // @spec workgroup size
const EXP: u32 = 0u; // @spec 1: also exp of a member's new parameters (members[j].w of them) into binding 21
const GATHER: u32 = 0u; // @spec 1: the minibatch in the workgroups from gfirst (bindings 22..)
const T0: u32 = 1u; // @spec 0: member 0 has no Polyak target binding
const T1: u32 = 1u; // @spec 0: member 1 has none
const T2: u32 = 1u; // @spec 0: member 2 has none
const T3: u32 = 1u; // @spec 0: member 3 has none

struct AdamParams {
    beta1: f32,
    beta2: f32,
    one_minus_beta1: f32,
    one_minus_beta2: f32,
    eps: f32,
    step_size: f32,
    bias_c2_sqrt: f32,
    count: u32,
    members: array<vec4<u32>, 4>, // (first workgroup, elements, polyak?, EXP: elements to exp)
    taus: array<vec4<f32>, 4>,    // (τ, 1 − τ rounded on the host, 0, 0)
}

// #if GATHER
// #include "minibatch.wgsl"
struct AdamGather {
    a: AdamParams,
    gfirst: vec4<u32>, // (first workgroup of the minibatch, 0, 0, 0)
    g: GatherParams,
}
@group(0) @binding(0) var<uniform> uj: AdamGather;
// #else
struct AdamAlone {
    a: AdamParams,
}
@group(0) @binding(0) var<uniform> uj: AdamAlone;
// #endif
@group(0) @binding(1) var<storage, read> g0: array<f32>;
@group(0) @binding(2) var<storage, read_write> p0: array<f32>;
@group(0) @binding(3) var<storage, read_write> m0: array<f32>;
@group(0) @binding(4) var<storage, read_write> v0: array<f32>;
// #if T0
@group(0) @binding(5) var<storage, read_write> t0: array<f32>;
// #endif
@group(0) @binding(6) var<storage, read> g1: array<f32>;
@group(0) @binding(7) var<storage, read_write> p1: array<f32>;
@group(0) @binding(8) var<storage, read_write> m1: array<f32>;
@group(0) @binding(9) var<storage, read_write> v1: array<f32>;
// #if T1
@group(0) @binding(10) var<storage, read_write> t1: array<f32>;
// #endif
@group(0) @binding(11) var<storage, read> g2: array<f32>;
@group(0) @binding(12) var<storage, read_write> p2: array<f32>;
@group(0) @binding(13) var<storage, read_write> m2: array<f32>;
@group(0) @binding(14) var<storage, read_write> v2: array<f32>;
// #if T2
@group(0) @binding(15) var<storage, read_write> t2: array<f32>;
// #endif
@group(0) @binding(16) var<storage, read> g3: array<f32>;
@group(0) @binding(17) var<storage, read_write> p3: array<f32>;
@group(0) @binding(18) var<storage, read_write> m3: array<f32>;
@group(0) @binding(19) var<storage, read_write> v3: array<f32>;
// #if T3
@group(0) @binding(20) var<storage, read_write> t3: array<f32>;
// #endif
// #if EXP
// exp of the new parameters of the member whose members[j].w is nonzero, its first members[j].w
// elements: exactly elementwise.wgsl's ew_exp of them (the learned temperature α = exp(log α),
// src/backend/wgpu/held.rs).
// #include "math.wgsl"
@group(0) @binding(21) var<storage, read_write> ex_out: array<f32>;
// #endif

// (new m, new v, new p) from (g, m, v, p).
fn step(g: f32, m_old: f32, v_old: f32, p_old: f32) -> vec3<f32> {
    let m = uj.a.beta1 * m_old + uj.a.one_minus_beta1 * g;
    let v = uj.a.beta2 * v_old + (uj.a.one_minus_beta2 * g) * g;
    let denom = sqrt(v) / uj.a.bias_c2_sqrt + uj.a.eps;
    return vec3<f32>(m, v, p_old - uj.a.step_size * (m / denom));
}

@compute @workgroup_size(WG)
fn adam_many(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let w = wid.x + wid.y * nwg.x;
// #if GATHER
    if (w >= uj.gfirst.x) {
        minibatch_at(uj.g, (w - uj.gfirst.x) * WG + lid);
        return;
    }
// #endif
    var j = 0u;
    for (var t = 1u; t < uj.a.count; t = t + 1u) {
        if (w >= uj.a.members[t].x) {
            j = t;
        }
    }
    let i = (w - uj.a.members[j].x) * WG + lid;
    if (i >= uj.a.members[j].y) {
        return;
    }
    let pol = uj.a.members[j].z != 0u;
    let tau = uj.a.taus[j].x;
    let keep = uj.a.taus[j].y;
    var np = 0.0; // the new parameter
    switch j {
        case 0u: {
            let r = step(g0[i], m0[i], v0[i], p0[i]);
            m0[i] = r.x; v0[i] = r.y; p0[i] = r.z; np = r.z;
// #if T0
            if (pol) { t0[i] = tau * r.z + keep * t0[i]; }
// #endif
        }
        case 1u: {
            let r = step(g1[i], m1[i], v1[i], p1[i]);
            m1[i] = r.x; v1[i] = r.y; p1[i] = r.z; np = r.z;
// #if T1
            if (pol) { t1[i] = tau * r.z + keep * t1[i]; }
// #endif
        }
        case 2u: {
            let r = step(g2[i], m2[i], v2[i], p2[i]);
            m2[i] = r.x; v2[i] = r.y; p2[i] = r.z; np = r.z;
// #if T2
            if (pol) { t2[i] = tau * r.z + keep * t2[i]; }
// #endif
        }
        default: {
            let r = step(g3[i], m3[i], v3[i], p3[i]);
            m3[i] = r.x; v3[i] = r.y; p3[i] = r.z; np = r.z;
// #if T3
            if (pol) { t3[i] = tau * r.z + keep * t3[i]; }
// #endif
        }
    }
// #if EXP
    if (i < uj.a.members[j].w) {
        ex_out[i] = m_exp(np);
    }
// #endif
}
