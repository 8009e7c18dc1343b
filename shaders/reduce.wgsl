// Deterministic reductions of the wgpu backend (losses, means, bias gradients). No float atomics:
// the scalar reductions run in ONE workgroup of WG invocations; invocation t sums elements
// t, t + WG, t + 2·WG, … in order, then a fixed binary tree combines the WG partial sums. The
// order is a function of (n, WG) only, so reruns are bitwise identical. WG = 1 is the simple
// reference kernel: one invocation summing in index order, exactly the CPU backend's order.
// Inputs in0..in6 (read-only), outputs out0..out5; `metrics[slot]` is one of the outputs. SAC's
// soft losses have bindings and parameters of their own (sl_*), so that they can run beside the
// critics' loss in one dispatch (`soft_losses_grad` with CRITIC).

// #include "targets.wgsl"

const WG: u32 = 256u; // @spec workgroup size (a power of two)
const SOFT: u32 = 0u; // @spec the soft_losses_grad entry: its parameters and bindings (see there)

struct RedParams {
    n: u32,
    slot: u32,
    cols: u32,   // col_sum: columns of dy
    off: u32,    // col_sum: first output element; half_mse_grad_pair with SETS: K
    f0: f32,
    f1: f32,     // half_mse_grad_pair with SETS: K as a float
    _pad1: f32,
    _pad2: f32,
// #if SOFT
    // soft_losses_grad only (the words above are the critics' loss's, with CRITIC)
    sl_n: u32,
    sl_value_slot: u32,
    sl_policy_slot: u32,
    sl_alpha_slot: u32, // with ALPHA
    sl_h_bar: f32,      // with ALPHA: the target entropy H̄
    _sl_pad0: u32,
    _sl_pad1: u32,
    _sl_pad2: u32,
// #endif
}

@group(0) @binding(0) var<uniform> p: RedParams;
@group(0) @binding(1) var<storage, read> in0: array<f32>;
@group(0) @binding(2) var<storage, read> in1: array<f32>;
@group(0) @binding(3) var<storage, read> in2: array<f32>;
@group(0) @binding(4) var<storage, read> in3: array<f32>;
@group(0) @binding(5) var<storage, read_write> out0: array<f32>;
@group(0) @binding(6) var<storage, read_write> out1: array<f32>;
@group(0) @binding(7) var<storage, read_write> out2: array<f32>;
@group(0) @binding(8) var<storage, read_write> out3: array<f32>;
@group(0) @binding(9) var<storage, read> in4: array<f32>;
@group(0) @binding(10) var<storage, read_write> out4: array<f32>;
@group(0) @binding(11) var<storage, read_write> out5: array<f32>;
// #if TWIN
@group(0) @binding(12) var<storage, read> in5: array<f32>;
@group(0) @binding(13) var<storage, read> in6: array<f32>;
// #endif
// #if SOFT
@group(0) @binding(20) var<storage, read> sl_pred: array<f32>;
@group(0) @binding(21) var<storage, read> sl_q1: array<f32>;
@group(0) @binding(22) var<storage, read> sl_q2: array<f32>;
@group(0) @binding(23) var<storage, read> sl_logp: array<f32>;
@group(0) @binding(24) var<storage, read> sl_alpha: array<f32>;
@group(0) @binding(25) var<storage, read_write> sl_target: array<f32>;
@group(0) @binding(26) var<storage, read_write> sl_grad: array<f32>;
@group(0) @binding(27) var<storage, read_write> sl_metrics: array<f32>;
@group(0) @binding(28) var<storage, read_write> sl_g_q1: array<f32>;
@group(0) @binding(29) var<storage, read_write> sl_g_q2: array<f32>;
@group(0) @binding(30) var<storage, read_write> sl_g_logp: array<f32>;
@group(0) @binding(31) var<storage, read_write> sl_g_log_alpha: array<f32>;
// #endif

var<workgroup> partial: array<f32, WG>;

// The adapter's one subgroup size (a power of two ≤ WG), or 0. With SG, the tree's last levels
// (the SG partial sums left in `partial`) combine in registers by an xor butterfly instead of
// through workgroup memory and a barrier each. The butterfly pairs lanes l and l ^ s; for l < s
// that is the tree's partial[l] + partial[l + s], and for l ≥ s the same two numbers the other way
// round (float addition commutes exactly), so every lane ends with the tree's partial[0]: bitwise
// the plain tree (SG = 0, the simple kernel beside it), which `tests/learner_gpu.rs` checks.
const SG: u32 = 0u; // @spec subgroup size for the tree's last levels (0: all levels in workgroup memory)

// An entry point's invocation builtins: the index, and the subgroup lane where SG is set.
struct Inv {
    @builtin(local_invocation_index) lid: u32,
// #if SG
    @builtin(subgroup_invocation_id) lane: u32,
// #endif
}

// The sum of every invocation's `v`, valid in invocation 0 (in every invocation with SG). Must be
// called by all invocations.
fn tree_sum(inv: Inv, v: f32) -> f32 {
    let lid = inv.lid;
    partial[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u && s >= SG; s = s / 2u) {
        if (lid < s) {
            partial[lid] = partial[lid] + partial[lid + s];
        }
        workgroupBarrier();
    }
// #if SG
    var t = partial[inv.lane];
    for (var s = SG / 2u; s > 0u; s = s / 2u) {
        t = t + subgroupShuffleXor(t, s);
    }
    return t;
// #else
    return partial[0];
// #endif
}

// out0[slot] = (Σ in0[..n]) / n
@compute @workgroup_size(WG)
fn mean(inv: Inv) {
    let lid = inv.lid;
    var s = 0.0;
    for (var i = lid; i < p.n; i = i + WG) {
        s = s + in0[i];
    }
    let total = tree_sum(inv, s);
    if (lid == 0u) {
        out0[p.slot] = total / f32(p.n);
    }
}

// e = pred (in0) − target (in1); grad (out0) = e / n; metrics (out1)[slot] = ½·(Σe² / n)
@compute @workgroup_size(WG)
fn half_mse_grad(inv: Inv) {
    let lid = inv.lid;
    let nf = f32(p.n);
    var s = 0.0;
    for (var i = lid; i < p.n; i = i + WG) {
        let e = in0[i] - in1[i];
        s = s + e * e;
        out0[i] = e / nf;
    }
    let total = tree_sum(inv, s);
    if (lid == 0u) {
        out1[p.slot] = 0.5 * (total / nf);
    }
}

// logp = in0, α = in1[0], H̄ = f0; g_log_alpha = out0, metrics = out1:
// m = Σ(logp + H̄)/n; metrics[slot] = −α·m; g[0] = −α·m.
@compute @workgroup_size(WG)
fn alpha_loss_grad(inv: Inv) {
    let lid = inv.lid;
    var s = 0.0;
    for (var i = lid; i < p.n; i = i + WG) {
        s = s + (in0[i] + p.f0);
    }
    let total = tree_sum(inv, s);
    if (lid == 0u) {
        let m = total / f32(p.n);
        let al = in1[0];
        out1[p.slot] = -al * m;
        out0[0] = -al * m;
    }
}

// Column sums (the bias gradient): out0[off + c] = Σ_{r < n} in0[r·cols + c], summed in row
// order by one invocation per column (so bitwise the CPU's order). Any number of workgroups.
// With RANGED, in dense.wgsl's ranged order instead (ranges.wgsl: n ≥ 64, 8 row ranges of
// ⌈n / 8⌉, each in row order, their sums added in order): bitwise the ones column of a ranged
// weight gradient.
// #include "ranges.wgsl"
const RANGED: u32 = 0u; // @spec the rows in dense.wgsl's ranges
@compute @workgroup_size(WG)
fn col_sum(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.x;
    if (c >= p.cols) {
        return;
    }
    let nr = range_count(p.n, RANGED == 1u);
    let kr = (p.n + nr - 1u) / nr;
    var s = 0.0;
    for (var q = 0u; q < nr; q = q + 1u) {
        var t = 0.0;
        for (var r = q * kr; r < min(p.n, (q + 1u) * kr); r = r + 1u) {
            t = t + in0[r * p.cols + c];
        }
        if (q == 0u) {
            s = t;
        } else {
            s = s + t;
        }
    }
    out0[p.off + c] = s;
}

// Two half_mse_grads of one target in one dispatch (the twin critics), each exactly as
// half_mse_grad: e = pred_m − target; grad_m = e / n; metrics[slot_m] = ½·(Σe² / n).
// pred₀ = in0, target = in1, pred₁ = in2; grad₀ = out0, metrics = out1, grad₁ = out2;
// slot₀ = p.slot, slot₁ = p.cols.
// With SETS the target is the averaged target of targets.wgsl, formed here row by row from the
// K parameter sets' values the fused MLP left in in1, set-major (TWIN = 0: in1[s·n + i]; TWIN = 1,
// SAC-v2's twin pairs: in1[(2s + m)·n + i], logp2 = in5, α = in6[0]), with r = in3, d = in4,
// γ = f0, K = p.off (f1 as a float), and stored into out3: the averaged target's combine and the
// critics' loss in one pass (src/backend/wgpu/target.rs). `target_sets` is the combine alone.
const SETS: u32 = 0u; // @spec form the target from the K sets' values (see above)
const TWIN: u32 = 0u; // @spec with SETS: the sets are twin-Q pairs (SAC-v2)

// The target of row i (with SETS: summed over the sets in set order, then targets.wgsl).
fn critic_target(i: u32) -> f32 {
// #if SETS
// #if TWIN
    var acc = min(in1[i], in1[p.n + i]);
    for (var s = 1u; s < p.off; s = s + 1u) {
        acc = acc + min(in1[2u * s * p.n + i], in1[(2u * s + 1u) * p.n + i]);
    }
    return twin_target_of(acc, p.f1, in3[i], in4[i], p.f0, in6[0], in5[i]);
// #else
    var acc = in1[i];
    for (var s = 1u; s < p.off; s = s + 1u) {
        acc = acc + in1[s * p.n + i];
    }
    return value_target_of(acc, p.f1, in3[i], in4[i], p.f0);
// #endif
// #else
    return in1[i];
// #endif
}

// The target of row i once this invocation has formed it (with SETS: read back from out3).
fn critic_target_again(i: u32) -> f32 {
// #if SETS
    return out3[i];
// #else
    return in1[i];
// #endif
}

// The averaged target alone (SETS), one invocation per row: out3[i] = the target of row i — the
// combine when no critics' loss follows it.
@compute @workgroup_size(WG)
fn target_sets(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = (wid.x + wid.y * nwg.x) * WG + lid;
    if (i < p.n) {
        out3[i] = critic_target(i);
    }
}

@compute @workgroup_size(WG)
fn half_mse_grad_pair(inv: Inv) {
    mse_pair(inv);
}

// The body of half_mse_grad_pair, run by one workgroup.
fn mse_pair(inv: Inv) {
    let lid = inv.lid;
    let nf = f32(p.n);
    var s0 = 0.0;
    for (var i = lid; i < p.n; i = i + WG) {
        let y = critic_target(i);
// #if SETS
        out3[i] = y;
// #endif
        let e = in0[i] - y;
        s0 = s0 + e * e;
        out0[i] = e / nf;
    }
    let t0 = tree_sum(inv, s0);
    if (lid == 0u) {
        out1[p.slot] = 0.5 * (t0 / nf);
    }
    workgroupBarrier();
    var s1 = 0.0;
    for (var i = lid; i < p.n; i = i + WG) {
        let e = in2[i] - critic_target_again(i);
        s1 = s1 + e * e;
        out2[i] = e / nf;
    }
    let t1 = tree_sum(inv, s1);
    if (lid == 0u) {
        out1[p.cols] = 0.5 * (t1 / nf);
    }
}

// Up to three means of one length in one dispatch, each exactly as `mean`:
// out0[slot_m] = (Σ in_m[..n]) / n for m < f0 (the count); slots p.slot, p.cols, p.off.
@compute @workgroup_size(WG)
fn mean3(inv: Inv) {
    let lid = inv.lid;
    let count = u32(p.f0);
    for (var m = 0u; m < 3u; m = m + 1u) {
        if (m < count) {
            var s = 0.0;
            for (var i = lid; i < p.n; i = i + WG) {
                if (m == 0u) {
                    s = s + in0[i];
                } else if (m == 1u) {
                    s = s + in1[i];
                } else {
                    s = s + in2[i];
                }
            }
            let total = tree_sum(inv, s);
            if (lid == 0u) {
                let slot = select(select(p.off, p.cols, m == 1u), p.slot, m == 0u);
                out0[slot] = total / f32(p.n);
            }
            workgroupBarrier();
        }
    }
}

// SAC's soft losses from (q1, q2, logp, α) = (sl_q1, sl_q2, sl_logp, sl_alpha[0]) over sl_n rows,
// each part compiled in only when its `// @spec` flag is set, so one dispatch computes either or
// both, into sl_metrics:
// VALUE (SAC-v1's value loss, exactly soft_value_target then half_mse_grad): t = min(q1, q2) −
//   α·logp → sl_target; e = pred (sl_pred) − t; grad (sl_grad) = e / n; metrics[sl_value_slot]
//   = ½·(Σe² / n).
// POLICY: J = mean(α·logp − min(q1, q2)) → metrics[sl_policy_slot]; g_q1 = −[q1 ≤ q2]/n,
//   g_q2 = −[q1 > q2]/n (the min's gradient to q1 on ties), g_logp = α/n.
// One workgroup each, in workgroup order (src/backend/wgpu/held.rs):
// CRITIC: half_mse_grad_pair first (its parameters the first words, its bindings its own), which
//   neither reads nor writes what the soft losses do (its metrics slots are others);
// then the soft losses;
// ALPHA: then the temperature's loss of the same step from the same logp and α, exactly
//   alpha_loss_grad: m = Σ(logp + H̄)/n, metrics[sl_alpha_slot] = −α·m, sl_g_log_alpha[0] = −α·m.
const VALUE: u32 = 1u;  // @spec compute the value loss
const POLICY: u32 = 1u; // @spec compute the policy loss
const CRITIC: u32 = 0u; // @spec the critics' loss in workgroup 0
const ALPHA: u32 = 0u;  // @spec the temperature's loss in the last workgroup

// #if SOFT
@compute @workgroup_size(WG)
fn soft_losses_grad(inv: Inv, @builtin(workgroup_id) wid: vec3<u32>) {
    var w = wid.x;
// #if CRITIC
    if (w == 0u) {
        mse_pair(inv);
        return;
    }
    w = w - 1u;
// #endif
    if (w == 0u) {
        soft_losses(inv);
        return;
    }
// #if ALPHA
    let lid = inv.lid;
    var s = 0.0;
    for (var i = lid; i < p.sl_n; i = i + WG) {
        s = s + (sl_logp[i] + p.sl_h_bar);
    }
    let total = tree_sum(inv, s);
    if (lid == 0u) {
        let m = total / f32(p.sl_n);
        let al = sl_alpha[0];
        sl_metrics[p.sl_alpha_slot] = -al * m;
        sl_g_log_alpha[0] = -al * m;
    }
// #endif
}

// The soft losses, run by one workgroup.
fn soft_losses(inv: Inv) {
    let lid = inv.lid;
    let n = p.sl_n;
    let nf = f32(n);
    let al = sl_alpha[0];
// #if VALUE
    var s = 0.0;
    for (var i = lid; i < n; i = i + WG) {
        let t = min(sl_q1[i], sl_q2[i]) - al * sl_logp[i];
        sl_target[i] = t;
        let e = sl_pred[i] - t;
        s = s + e * e;
        sl_grad[i] = e / nf;
    }
    let total = tree_sum(inv, s);
    if (lid == 0u) {
        sl_metrics[p.sl_value_slot] = 0.5 * (total / nf);
    }
    workgroupBarrier(); // `partial` is reused
// #endif
// #if POLICY
    var s2 = 0.0;
    for (var i = lid; i < n; i = i + WG) {
        let a = sl_q1[i];
        let b = sl_q2[i];
        s2 = s2 + (al * sl_logp[i] - min(a, b));
        let first = a <= b;
        sl_g_q1[i] = select(0.0, -1.0 / nf, first);
        sl_g_q2[i] = select(-1.0 / nf, 0.0, first);
        sl_g_logp[i] = al / nf;
    }
    let total2 = tree_sum(inv, s2);
    if (lid == 0u) {
        sl_metrics[p.sl_policy_slot] = total2 / nf;
    }
// #endif
}
// #endif
