// k-group probe (benches/coop_probe.rs; not part of the trainer): Y[M×N] = X[M×K] · Wᵀ, W [N×K],
// all row-major, float32 — a layer forward without bias — with the k loop split across groups
// of invocations inside one workgroup. The question it answers: at batch 256 the trainer's
// products are latency-bound (a 256³ product on 128 workgroups of 16×32 takes ≈ 13 µs, ≈ 8 µs
// above the dispatch floor, at 2.5 TFLOP/s), each invocation running a 256-deep chain of a few
// accumulators. Splitting k over G groups shortens every chain G times and gives each invocation
// G times more independent accumulators for the same work; the G partial sums then meet in
// workgroup memory and are added in group order (a fixed order: deterministic, but not the
// single k-order accumulator of dense.wgsl, so a trainer kernel built this way would give up
// bitwise equality with the unfused chain, as the opt-in k-split of session 12 does).
//
// A workgroup of 256 invocations owns a BM × BN output block; invocation i is thread t = i % TPG
// of group g = i / TPG, owning TM × TN outputs of the block and k range [g·K/G, (g + 1)·K/G).
// Operands are read straight from global memory, four k at a time (one vec4 per row of X and
// per row of W: K must be a multiple of 4·G), relying on L1 for the reuse between invocations;
// nothing is staged. The probe specialises BM, BN, G, TM and TN by rewriting the `const` lines
// below, and runs only shapes whose M, N are multiples of the block.

struct Dims {
    m: u32,
    n: u32,
    k: u32,
    pad: u32,
}

const BM: u32 = 32u; // @probe output rows per workgroup
const BN: u32 = 32u; // @probe output columns per workgroup
const G: u32 = 4u;   // @probe k groups
const TM: u32 = 4u;  // @probe rows per invocation
const TN: u32 = 4u;  // @probe columns per invocation
const TPG: u32 = 256u / G;
const CT: u32 = BN / TN;

@group(0) @binding(0) var<uniform> d: Dims;
@group(0) @binding(3) var<storage, read> xf: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> wf: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

var<workgroup> part: array<f32, BM * BN * G>;

@compute @workgroup_size(256)
fn kgroups(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let g = li / TPG;
    let t = li % TPG;
    let r0 = (t / CT) * TM;
    let c0 = (t % CT) * TN;
    let m0 = wg.y * BM + r0;
    let n0 = wg.x * BN + c0;
    let k4 = d.k / 4u; // row stride in vec4s
    let kc = k4 / G;
    var acc: array<f32, TM * TN>;
    for (var q = g * kc; q < (g + 1u) * kc; q++) {
        var xa: array<vec4<f32>, TM>;
        var wb: array<vec4<f32>, TN>;
        for (var i = 0u; i < TM; i++) {
            xa[i] = xf[(m0 + i) * k4 + q];
        }
        for (var j = 0u; j < TN; j++) {
            wb[j] = wf[(n0 + j) * k4 + q];
        }
        for (var i = 0u; i < TM; i++) {
            for (var j = 0u; j < TN; j++) {
                var s = acc[i * TN + j];
                s += xa[i].x * wb[j].x;
                s += xa[i].y * wb[j].y;
                s += xa[i].z * wb[j].z;
                s += xa[i].w * wb[j].w;
                acc[i * TN + j] = s;
            }
        }
    }
    for (var i = 0u; i < TM; i++) {
        for (var j = 0u; j < TN; j++) {
            part[g * BM * BN + (r0 + i) * BN + c0 + j] = acc[i * TN + j];
        }
    }
    workgroupBarrier();
    for (var o = li; o < BM * BN; o += 256u) {
        var s = part[o];
        for (var h = 1u; h < G; h++) {
            s += part[h * BM * BN + o];
        }
        y[(wg.y * BM + o / BN) * d.n + wg.x * BN + o % BN] = s;
    }
}
