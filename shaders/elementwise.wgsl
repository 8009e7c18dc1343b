// Elementwise kernels of the wgpu backend, one invocation per element i < n. Each entry point's
// comment names its operands; inputs are in0..in4 (read-only), outputs out0..out2. Arithmetic is
// written in the same order as the CPU backend (src/backend/cpu.rs) so results agree to rounding
// (bitwise where the GPU does not contract a·b + c into an fma).

// #include "math.wgsl"
// #include "targets.wgsl"

const WG: u32 = 256u; // @spec workgroup size

struct EwParams {
    n: u32,
    k: u32,      // twin_min_acc: index of the parameter set (0 initialises the sum)
    _pad0: u32,
    _pad1: u32,
    f0: f32,
    f1: f32,
    f2: f32,
    f3: f32,
    f4: f32,
    f5: f32,
    f6: f32,
    f7: f32,
}

@group(0) @binding(0) var<uniform> p: EwParams;
@group(0) @binding(1) var<storage, read> in0: array<f32>;
@group(0) @binding(2) var<storage, read> in1: array<f32>;
@group(0) @binding(3) var<storage, read> in2: array<f32>;
@group(0) @binding(4) var<storage, read> in3: array<f32>;
@group(0) @binding(5) var<storage, read> in4: array<f32>;
@group(0) @binding(6) var<storage, read_write> out0: array<f32>;
@group(0) @binding(7) var<storage, read_write> out1: array<f32>;
@group(0) @binding(8) var<storage, read_write> out2: array<f32>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid;
}

// out0 += in0
@compute @workgroup_size(WG)
fn add_assign(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        out0[i] = out0[i] + in0[i];
    }
}

// out0 = exp(in0)
@compute @workgroup_size(WG)
fn ew_exp(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        out0[i] = m_exp(in0[i]);
    }
}

// out0 = min(in0, in1)
@compute @workgroup_size(WG)
fn ew_min(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        out0[i] = min(in0[i], in1[i]);
    }
}

// target out0 ← τ·online in0 + keep·out0, τ = f0, keep = f1 = 1 − τ (rounded on the host).
@compute @workgroup_size(WG)
fn polyak(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        out0[i] = p.f0 * in0[i] + p.f1 * out0[i];
    }
}

// Adam: p = out0, g = in0, m = out1, v = out2; f0 β₁, f1 β₂, f2 1−β₁, f3 1−β₂, f4 ε,
// f5 step_size, f6 √(1−β₂ᵗ) (see backend::AdamStep).
@compute @workgroup_size(WG)
fn adam(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i >= p.n) {
        return;
    }
    let g = in0[i];
    let m = p.f0 * out1[i] + p.f2 * g;
    let v = p.f1 * out2[i] + (p.f3 * g) * g;
    out1[i] = m;
    out2[i] = v;
    let denom = sqrt(v) / p.f6 + p.f4;
    out0[i] = out0[i] - p.f5 * (m / denom);
}

// out0 = min(q1 = in0, q2 = in1) − α·logp, logp = in2, α = in3[0]
@compute @workgroup_size(WG)
fn soft_value_target(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                     @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        out0[i] = min(in0[i], in1[i]) - in3[0] * in2[i];
    }
}

// y = out0 = r + (γ·(1 − d))·(acc / K); r = in0, d = in1, acc = in2 (Σ_k V_k), γ = f0, K = f1.
@compute @workgroup_size(WG)
fn value_target(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        out0[i] = value_target_of(in2[i], p.f1, in0[i], in1[i], p.f0);
    }
}

// acc = out0: k == 0 ? min(q1, q2) : acc + min(q1, q2); q1 = in0, q2 = in1.
@compute @workgroup_size(WG)
fn twin_min_acc(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        let m = min(in0[i], in1[i]);
        if (p.k == 0u) {
            out0[i] = m;
        } else {
            out0[i] = out0[i] + m;
        }
    }
}

// y = out0 = r + (γ·(1 − d))·(acc / K − α·logp2); r = in0, d = in1, acc = in2, logp2 = in3,
// α = in4[0], γ = f0, K = f1.
@compute @workgroup_size(WG)
fn twin_target(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        out0[i] = twin_target_of(in2[i], p.f1, in0[i], in1[i], p.f0, in4[0], in3[i]);
    }
}
