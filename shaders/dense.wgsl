// Dense layer / general strided matrix product, fused with bias, accumulation and activation:
//
//     C[m, n] = act( alpha · Σ_k A(m, k) · B(n, k)  +  bias[n]  +  beta · C[m, n] ) · mask(m, n)
//
// (flag bit 3, the fused bias gradient: B's last column n − 1 is a virtual column of ones and output
// column n − 1 is stored at c[ones_off + m]; Σ_k A(m, k)·1 sums in the same k order as a separate
// column sum, so it is bitwise that sum)
// with the optional mask(m, n) = [x[mask_off + m·c_sm + n·c_sn] > 0] (0 for NaN x) (the ReLU derivative of the
// layer input x, fusing the previous layer's activation backward into the data gradient)
// with A(m, k) = a[a_off + m·a_sm + k·a_sk], B(n, k) = b[b_off + n·b_sn + k·b_sk] and
// C[m, n] = c[c_off + m·c_sm + n·c_sn] (all offsets and strides in f32 elements). The layer forward
// Y = act(X·Wᵀ + b), X [M×K] and W [N×K] row-major, is a_sm = K, a_sk = 1, b_sn = K, b_sk = 1;
// the data gradient dX = dY·W and the weight gradient dW = dYᵀ·X are the same kernel with the
// strides swapped (see src/gpu/dense.rs).
//
// Two entry points with identical results up to float summation order:
//   dense_naive  one invocation per output, a plain k loop (the readable reference);
//   dense_tiled  a BM×BN output tile per workgroup, BK-deep tiles of A and B staged in workgroup
//                memory, each invocation accumulating a TM×TN register tile (rows ty + i·TY, or
//                TM·ty + i with AV; columns tx + j·TX, or TN·tx + j with BV; which invocations
//                share a warp: DW).
//
// Paired variant (PAIR = 1, the twin critics as one ensemble dispatch): grid z selects member
// 0 or 1; member 1 reads a1, b1, bias1, mask1 and writes c1 (bindings 6–10) with the same shape
// and offsets, so each member's outputs are exactly those of a single dispatch on its buffers.
// With SUM = 1 as well (dense_naive, or dense_tiled with TM = TN = 1; grid z = 1) every output is the sum of both members'
// products, acc₀ + acc₁ (each summed in k order), stored to c — the summed input gradient of
// the pair; flags must be 0 (bit 6, the ranged order, aside) and alpha 1 then.
//
// Dual variant (DUAL = 1, a hidden layer's whole backward in one dispatch): two jobs sharing A
// (= dY) laid end to end along grid x — job 0 (the first split.x workgroups, split.y per row of
// tiles) is the weight gradient C = c with B = b (= X); job 1 (split.z per row) is the data
// gradient with B read from the `bias` binding (= W), the mask from `mask` (= X) and C stored to
// c2 (binding 11; member 1's at 12). Each job has its own DenseParams; A_KC = B_KC = 2 reads
// the load orders from flags bits 4 and 5. Per output, exactly the single dispatch's arithmetic.
// With BESIDE = 1 as well, a third job (the workgroups from split.w on, split.z per row) is a
// second data gradient through the same W, the job-1 product of another batch: A from binding 13,
// the mask from 14, C stored to 15 (member 1's at 16, 17, 18) — the twin critics' backward on
// (s, a) beside the policy gradient's pass through them on (s, ã).
// With SUM = 1 as well (PAIR, DUAL, BESIDE; TM = TN = 1), SUM applies to job 2 alone: its
// workgroups at grid z = 0 store the sum of both members' products to c3 (15) and those at z = 1
// leave (the critics' input-layer weight gradients beside the summed action gradient; job 1 then
// has no tiles).
// With TWO = 1 (and PAIR, DUAL), member 1 is a different layer (π's head beside V's): its jobs
// and split are pu.j0b, pu.j1b, pu.splitb, and the workgroups past a member's own tiles leave.
//
// k-split (KSPLIT = 1, a long-k product with few output tiles: the weight gradients at a large
// batch, whose k is the batch): two dispatches. The first, dense_tiled with KSPLIT, gives each
// workgroup one tile of one of R k ranges [r·split_k, min(k, (r + 1)·split_k)) — grid y is
// r·split_rows + tile row — and stores the range's plain sum, no epilogue, to slab r of the
// output binding: c[c_off + (r·m + mm)·n + nn] (member 1's to c1). The second, dense_ksum, one
// invocation per output, adds the R slabs (read through binding 1, a1 for member 1) in range
// order starting from slab 0 and applies the epilogue of a single dispatch to the original C.
// So an output is a sum of range sums, each in k order: a different summation order from the
// one-accumulator kernels, fixed by the shapes (src/gpu/dense.rs `auto_split`), never by timing.
//
// With TGB = 1 as well (the dispatch above), job 2's sum is g_a = ∂L/∂ã, rows × A row-major from
// element 0 (A = its n): each element's store also stores the tanh-Gaussian backward of it
// (tanh_gaussian.wgsl `tg_backward`, as policy.wgsl's tanh_gaussian_backward) — from the policy
// head (19), ε (20), a (21) and g_logp (22) into d_head (23) — so that backward needs no dispatch
// of its own (src/backend/wgpu/held.rs).
//
// With HEAD = 1 (and PAIR, DUAL, BESIDE; never TWO), the dispatch is also the backward of the
// layer above, a rank-one head (the critics' Q heads, src/backend/wgpu/held.rs): the head's data
// gradient, the A of jobs 0–2, is formed where those jobs load A — element i is exactly what the
// head's own dispatch computes for it, from the head's output gradient (the A bindings 1, 6, 13,
// 16 hold it now), its W (from the bias binding, = the parameters) and its input's ReLU mask
// (24, 26, 28, 30), by pu.j1b's arithmetic — and stored once (by the first tile column of jobs 1
// and 2) to the head's data-gradient buffers (25, 27, 29, 31), as that dispatch would; a fourth
// job, the workgroups from pu.splitb.x on (pu.splitb.y per row), is the head's weight gradient
// pu.j0b with B = its input (24, 26) into c. pu.splitb.z = 1 where the head's own dispatch ran
// tiled over a padded k (its sum then ends in + 0). TWO's member-1 fields hold these: the two
// never meet.
//
// Ranged k order (RANGED = 1, the backend's `WgpuOptions::kgroups`; src/gpu/dense.rs `k_ranges`): a
// product of k ≥ KR_MIN_K sums k in KR ranges [r·kr, min(k, (r + 1)·kr)), kr = ⌈k / KR⌉, each in
// k order from 0, and adds the range sums in range order (t = s₀, then t + s₁, …) before the
// epilogue. Both kernels sum so (naive_dot; dense_tiled one range after another, or with KG = KR
// groups of invocations — grid z of the workgroup — each summing one range of the same output
// tile at once, the partial sums then added in range order by group 0). A fixed order, other
// than k order: the same bits from every kernel and tiling, not the bits of RANGED = 0.
//
// Specialisation: the `// @spec` constants below are rewritten when the pipeline is built
// (src/gpu/shaders.rs); the defaults make this file valid WGSL on its own.

const ACT: u32 = 0u;   // @spec activation: 0 identity, 1 ReLU
const BM: u32 = 64u;   // @spec tile rows (M) per workgroup
const BN: u32 = 64u;   // @spec tile columns (N) per workgroup
const BK: u32 = 16u;   // @spec k depth of a staged tile
const TM: u32 = 4u;    // @spec register-tile rows per invocation
const TN: u32 = 4u;    // @spec register-tile columns per invocation
const A_KC: u32 = 1u;  // @spec 1: load A tiles k-fastest (a_sk = 1), 0: m-fastest (a_sm = 1), 2: flags bit 4
const B_KC: u32 = 1u;  // @spec 1: load B tiles k-fastest (b_sk = 1), 0: n-fastest (b_sn = 1), 2: flags bit 5
const NX: u32 = 16u;   // @spec dense_naive workgroup width (n)
const NY: u32 = 16u;   // @spec dense_naive workgroup height (m)
const PAIR: u32 = 0u;  // @spec 1: two members (bindings 6–10, grid z)
const SUM: u32 = 0u;   // @spec 1 (with PAIR, dense_naive): store the sum of both members
const DUAL: u32 = 0u;  // @spec 1: two jobs (weight and data gradient of a layer), binding 11 (12)
const BESIDE: u32 = 0u; // @spec 1 (with DUAL): a third job, a data gradient beside (bindings 13–18)
const TWO: u32 = 0u;   // @spec 1 (with PAIR and DUAL): member 1 has its own jobs (pu.j0b, …)
const AV: u32 = 0u;    // @spec 1 (TM ≥ 2, BM a multiple of 4): an invocation's TM rows adjacent, read as one load per k
const BV: u32 = 0u;    // @spec 1 (TN = 4, BN a multiple of 4): an invocation's 4 columns adjacent, read as one vec4 per k
const DW: u32 = 0u;    // @spec 1 (TX a multiple of 8, TY of 4): a warp is 8 × 4 invocations (else TX-major rows)
const TPAD: u32 = 0u;  // @spec padding of the staged tiles' k rows (0 or 4 floats)
const KSPLIT: u32 = 0u; // @spec 1 (dense_tiled, no PAIR sum / DUAL): the first pass of a k-split product
const TGB: u32 = 0u;   // @spec 1 (with DUAL, BESIDE, SUM): the tanh-Gaussian backward of job 2's sum (bindings 19–23)
const HEAD: u32 = 0u;  // @spec 1 (with PAIR, DUAL, BESIDE): the rank-one head above in this dispatch (bindings 24–31)
const RANGED: u32 = 0u; // @spec 1: k in KR ranges, each summed in order, the sums added in order (see the top)
const KG: u32 = 1u;    // @spec dense_tiled's k groups: 1, or KR (RANGED; one range per group)
// #include "ranges.wgsl"

const TX: u32 = BN / TN; // invocations along n
const TY: u32 = BM / TM; // invocations along m
const NT: u32 = TX * TY; // invocations per k group (the workgroup is KG groups)
// Row strides of the staged tiles (one row per k). Padded, a k-contiguous staging store — lanes
// along k, the same m — spreads over 8 banks instead of one (16 lanes of a warp at BK = 16 met in
// a single bank when the stride was BM = 32 or BN = 64).
const SA: u32 = BM + TPAD;
const SB: u32 = BN + TPAD;

struct DenseParams {
    m: u32, n: u32, k: u32,
    flags: u32,   // bit 0: add bias, bit 1: accumulate (read C, beta), bit 2: ReLU mask, bit 3: ones column
                  // bit 6: the ranged order (with RANGED, which the host sets where any job has it)
    a_off: u32, a_sm: u32, a_sk: u32,
    b_off: u32, b_sn: u32, b_sk: u32,
    c_off: u32, c_sm: u32, c_sn: u32,
    bias_off: u32,
    alpha: f32,
    beta: f32,
    mask_off: u32,
    ones_off: u32, // flag bit 3: where output column n − 1 goes (c[ones_off + m])
    // A k-split product (see the top): the first pass's k per range, or dense_ksum's number of ranges.
    split_k: u32,
    split_rows: u32, // the first pass's tile rows per range (grid y = range · split_rows + tile row)
}

// #if DUAL
struct DualParams {
    j0: DenseParams,
    j1: DenseParams,
    // (workgroups of job 0, tiles per row of job 0, tiles per row of jobs 1 and 2, first
    // workgroup of job 2)
    split: vec4<u32>,
    j2: DenseParams, // BESIDE only
    j0b: DenseParams, // TWO only: member 1's jobs and split (HEAD: the head's jobs and split)
    j1b: DenseParams,
    splitb: vec4<u32>,
}
@group(0) @binding(0) var<uniform> pu: DualParams;
var<private> p: DenseParams;
// #else
@group(0) @binding(0) var<uniform> p: DenseParams;
// #endif
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;
@group(0) @binding(5) var<storage, read> mask: array<f32>;

// The member this invocation works on (grid z; always 0 without PAIR) and its job (DUAL).
var<private> member: u32;
var<private> job: u32;
var<private> k_range: u32; // KSPLIT: the workgroup's k range
var<private> hbatch: u32;   // HEAD: the batch whose head gradient jobs 0–2 form (1 for job 2)
var<private> hstore: bool;  // HEAD: whether this invocation stores the head gradient it forms
var<private> k_end: u32;    // dense_tiled: the end of the k range being summed (staging reads 0 past it)
var<private> ga: u32;       // dense_tiled: the k group's A and B tiles in workgroup memory
var<private> gb: u32;

// #if PAIR
@group(0) @binding(6) var<storage, read> a1: array<f32>;
@group(0) @binding(7) var<storage, read> b1: array<f32>;
@group(0) @binding(8) var<storage, read> bias1: array<f32>;
@group(0) @binding(9) var<storage, read_write> c1: array<f32>;
@group(0) @binding(10) var<storage, read> mask1: array<f32>;

fn ld_a(i: u32) -> f32 { if (member == 1u) { return a1[i]; } return a[i]; }
fn rd_b(i: u32) -> f32 { if (member == 1u) { return b1[i]; } return b[i]; }
fn ld_bias(i: u32) -> f32 { if (member == 1u) { return bias1[i]; } return bias[i]; }
fn ld_mask(i: u32) -> f32 { if (member == 1u) { return mask1[i]; } return mask[i]; }
fn ld_c(i: u32) -> f32 { if (member == 1u) { return c1[i]; } return c[i]; }
fn wr_c(i: u32, v: f32) { if (member == 1u) { c1[i] = v; } else { c[i] = v; } }
fn a_src1(i: u32) -> f32 { if (i == NONE) { return 0.0; } return a1[i]; }
fn b_src1(i: u32) -> f32 { if (i >= ONES) { return select(0.0, 1.0, i == ONES); } return b1[i]; }
fn w_src1(i: u32) -> f32 { if (i >= ONES) { return select(0.0, 1.0, i == ONES); } return bias1[i]; }
// #else
fn ld_a(i: u32) -> f32 { return a[i]; }
fn rd_b(i: u32) -> f32 { return b[i]; }
fn ld_bias(i: u32) -> f32 { return bias[i]; }
fn ld_mask(i: u32) -> f32 { return mask[i]; }
fn ld_c(i: u32) -> f32 { return c[i]; }
fn wr_c(i: u32, v: f32) { c[i] = v; }
fn a_src1(i: u32) -> f32 { return a_src0(i); } // never called without PAIR
fn b_src1(i: u32) -> f32 { return b_src0(i); }
fn w_src1(i: u32) -> f32 { return w_src0(i); }
// #endif

// Tile staging loads by element index: NONE (outside the matrix) reads 0, ONES (the virtual ones
// column of B) reads 1. One function per binding, so that a vec4 of loads is straight-line code
// with the member / job branch taken once per four loads (ld_a4, ld_b4).
const NONE: u32 = 0xffffffffu;
const ONES: u32 = 0xfffffffeu;
fn a_src0(i: u32) -> f32 { if (i == NONE) { return 0.0; } return a[i]; }
fn a_src2(i: u32) -> f32 { if (i == NONE) { return 0.0; } return ld_a2(i); }
fn b_src0(i: u32) -> f32 { if (i >= ONES) { return select(0.0, 1.0, i == ONES); } return b[i]; }
fn w_src0(i: u32) -> f32 { if (i >= ONES) { return select(0.0, 1.0, i == ONES); } return bias[i]; }

fn ld_a4(i: vec4<u32>) -> vec4<f32> {
    if (HEAD == 1u && job < 3u) {
        return vec4<f32>(hd_src(i.x), hd_src(i.y), hd_src(i.z), hd_src(i.w));
    }
    if (BESIDE == 1u && job == 2u) {
        return vec4<f32>(a_src2(i.x), a_src2(i.y), a_src2(i.z), a_src2(i.w));
    }
    if (PAIR == 1u && member == 1u) {
        return vec4<f32>(a_src1(i.x), a_src1(i.y), a_src1(i.z), a_src1(i.w));
    }
    return vec4<f32>(a_src0(i.x), a_src0(i.y), a_src0(i.z), a_src0(i.w));
}

// B of the job: job 1 of a dual dispatch reads B = W from the bias binding.
fn ld_b4(i: vec4<u32>) -> vec4<f32> {
    if (HEAD == 1u && job == 3u) {
        return vec4<f32>(hx_src(i.x), hx_src(i.y), hx_src(i.z), hx_src(i.w));
    }
    let m1 = PAIR == 1u && member == 1u;
    if (DUAL == 1u && job >= 1u) {
        if (m1) { return vec4<f32>(w_src1(i.x), w_src1(i.y), w_src1(i.z), w_src1(i.w)); }
        return vec4<f32>(w_src0(i.x), w_src0(i.y), w_src0(i.z), w_src0(i.w));
    }
    if (m1) { return vec4<f32>(b_src1(i.x), b_src1(i.y), b_src1(i.z), b_src1(i.w)); }
    return vec4<f32>(b_src0(i.x), b_src0(i.y), b_src0(i.z), b_src0(i.w));
}

// #if DUAL
@group(0) @binding(11) var<storage, read_write> c2: array<f32>;
// #if PAIR
@group(0) @binding(12) var<storage, read_write> c21: array<f32>;
fn wr_c2(i: u32, v: f32) { if (member == 1u) { c21[i] = v; } else { c2[i] = v; } }
// #else
fn wr_c2(i: u32, v: f32) { c2[i] = v; }
// #endif
// Jobs 1 and 2 (the data gradients) read B = W from the bias binding; job 1 stores to c2, job 2
// to its own output.
fn ld_b(i: u32) -> f32 {
    if (HEAD == 1u && job == 3u) { return hd_x(i); }
    if (job >= 1u) { return ld_bias(i); }
    return rd_b(i);
}
fn st_c(i: u32, v: f32) {
    if (job == 2u) { wr_c3(i, v); } else if (job == 1u) { wr_c2(i, v); } else { wr_c(i, v); }
}
// #if BESIDE
@group(0) @binding(13) var<storage, read> a2: array<f32>;
@group(0) @binding(14) var<storage, read> mask2: array<f32>;
@group(0) @binding(15) var<storage, read_write> c3: array<f32>;
// #if PAIR
@group(0) @binding(16) var<storage, read> a21: array<f32>;
@group(0) @binding(17) var<storage, read> mask21: array<f32>;
@group(0) @binding(18) var<storage, read_write> c31: array<f32>;
fn ld_a2(i: u32) -> f32 { if (member == 1u) { return a21[i]; } return a2[i]; }
fn ld_mask2(i: u32) -> f32 { if (member == 1u) { return mask21[i]; } return mask2[i]; }
fn wr_c3(i: u32, v: f32) { if (member == 1u) { c31[i] = v; } else { c3[i] = v; } }
// #else
fn ld_a2(i: u32) -> f32 { return a2[i]; }
fn ld_mask2(i: u32) -> f32 { return mask2[i]; }
fn wr_c3(i: u32, v: f32) { c3[i] = v; }
// #endif
// #else
fn ld_a2(i: u32) -> f32 { return ld_a(i); } // never called without BESIDE
fn ld_mask2(i: u32) -> f32 { return ld_mask(i); }
fn wr_c3(i: u32, v: f32) { wr_c2(i, v); }
// #endif

// Select this workgroup's job from its linear index along x: sets p and job, returns the
// job-local tile coordinates.
fn pick_job(wx: u32) -> vec2<u32> {
    if (TWO == 1u && member == 1u) {
        if (wx < pu.splitb.x) {
            job = 0u;
            p = pu.j0b;
            return vec2<u32>(wx % pu.splitb.y, wx / pu.splitb.y);
        }
        job = 1u;
        p = pu.j1b;
        let t = wx - pu.splitb.x;
        return vec2<u32>(t % pu.splitb.z, t / pu.splitb.z);
    }
    if (HEAD == 1u && wx >= pu.splitb.x) {
        job = 3u;
        p = pu.j0b;
        hbatch = 0u;
        hstore = false;
        let t = wx - pu.splitb.x;
        return vec2<u32>(t % pu.splitb.y, t / pu.splitb.y);
    }
    if (wx < pu.split.x) {
        job = 0u;
        p = pu.j0;
        hbatch = 0u;
        hstore = false;
        return vec2<u32>(wx % pu.split.y, wx / pu.split.y);
    }
    var t = wx - pu.split.x;
    job = 1u;
    p = pu.j1;
    if (BESIDE == 1u && wx >= pu.split.w) {
        job = 2u;
        p = pu.j2;
        t = wx - pu.split.w;
    }
    let tile = vec2<u32>(t % pu.split.z, t / pu.split.z);
    hbatch = select(0u, 1u, job == 2u);
    hstore = tile.x == 0u; // the first tile column of a data gradient loads every A element once
    return tile;
}

// The k extent of this workgroup's job, from uniform values only (it bounds a loop with barriers).
fn k_of(wx: u32, z: u32) -> u32 {
    if (HEAD == 1u && wx >= pu.splitb.x) {
        return pu.j0b.k;
    }
    if (TWO == 1u && z == 1u) {
        return select(pu.j1b.k, pu.j0b.k, wx < pu.splitb.x);
    }
    if (BESIDE == 1u && wx >= pu.split.w) {
        return pu.j2.k;
    }
    return select(pu.j1.k, pu.j0.k, wx < pu.split.x);
}

// TWO: whether workgroup wx of member z is past that member's tiles (the grid is as wide as the
// wider member). From uniform values only (it precedes barriers).
fn idle(wx: u32, z: u32) -> bool {
    if (SUM == 1u && z == 1u && in_job2(wx)) {
        return true;
    }
    return TWO == 1u && wx >= select(pu.split.w, pu.splitb.w, z == 1u);
}

// Whether workgroup wx does job 2 (BESIDE), from uniform values only.
fn in_job2(wx: u32) -> bool {
    return BESIDE == 1u && wx >= pu.split.w && !(HEAD == 1u && wx >= pu.splitb.x);
}
// #else
fn ld_b(i: u32) -> f32 { return rd_b(i); }
fn st_c(i: u32, v: f32) { wr_c(i, v); }
fn ld_a2(i: u32) -> f32 { return ld_a(i); } // never called without DUAL and BESIDE
fn ld_mask2(i: u32) -> f32 { return ld_mask(i); }
fn pick_job(wx: u32) -> vec2<u32> { return vec2<u32>(0u, 0u); }
fn k_of(wx: u32, z: u32) -> u32 { return p.k; }
fn idle(wx: u32, z: u32) -> bool { return false; }
fn in_job2(wx: u32) -> bool { return false; }
// #endif

// Whether workgroup wx sums both members (SUM: every workgroup, or with DUAL job 2 alone).
fn sums(wx: u32) -> bool {
    return SUM == 1u && (DUAL == 0u || in_job2(wx));
}

fn a_kc() -> bool {
    if (A_KC == 2u) {
        return (p.flags & 16u) != 0u;
    }
    return A_KC == 1u;
}

fn b_kc() -> bool {
    if (B_KC == 2u) {
        return (p.flags & 32u) != 0u;
    }
    return B_KC == 1u;
}

fn activate(x: f32) -> f32 {
    if (ACT == 1u) {
        return max(x, 0.0);
    }
    return x;
}

// Whether (flag bit 3) column nn is the virtual ones column.
fn is_ones(nn: u32) -> bool {
    return (p.flags & 8u) != 0u && nn + 1u == p.n;
}

// B(nn, kk): the ones column reads 1, everything else the buffer.
fn load_b(nn: u32, kk: u32) -> f32 {
    if (is_ones(nn)) {
        return 1.0;
    }
    return ld_b(p.b_off + nn * p.b_sn + kk * p.b_sk);
}

// The job's mask (job 2 of a BESIDE dispatch has its own).
fn ld_mask_j(i: u32) -> f32 {
    if (BESIDE == 1u && job == 2u) {
        return ld_mask2(i);
    }
    return ld_mask(i);
}

// The job's A in the naive kernel.
fn ld_a_j(i: u32) -> f32 {
    if (HEAD == 1u && job < 3u) {
        return hd_a(i);
    }
    if (BESIDE == 1u && job == 2u) {
        return ld_a2(i);
    }
    return ld_a(i);
}

// The epilogue shared by both kernels: scale, bias, accumulation, activation, store.
fn finish(mm: u32, nn: u32, dot: f32) {
    if (KSPLIT == 1u) {
        wr_c(p.c_off + (k_range * p.m + mm) * p.n + nn, dot); // the range's plain sum, in its slab
        return;
    }
    var v = p.alpha * dot;
    if ((p.flags & 1u) != 0u) {
        v = v + ld_bias(p.bias_off + nn);
    }
    var ci = p.c_off + mm * p.c_sm + nn * p.c_sn;
    if (is_ones(nn)) {
        ci = p.ones_off + mm;
    }
    if ((p.flags & 2u) != 0u) {
        v = v + p.beta * ld_c(ci);
    }
    v = activate(v);
    if ((p.flags & 4u) != 0u) {
        if (!(ld_mask_j(p.mask_off + mm * p.c_sm + nn * p.c_sn) > 0.0)) { // NaN masks out too
            v = 0.0;
        }
    }
    st_c(ci, v);
// #if TGB
    if (job == 2u && member == 0u) {
        tgb_store(mm, nn, v);
    }
// #endif
}

// #if TGB
// #include "tanh_gaussian.wgsl"
@group(0) @binding(19) var<storage, read> tg_head: array<f32>;
@group(0) @binding(20) var<storage, read> tg_eps: array<f32>;
@group(0) @binding(21) var<storage, read> tg_act: array<f32>;
@group(0) @binding(22) var<storage, read> tg_glogp: array<f32>;
@group(0) @binding(23) var<storage, read_write> tg_dhead: array<f32>;

// d_head of row r, action j from g_a[r, j] = ga (job 2's p.n is A).
fn tgb_store(r: u32, j: u32, ga: f32) {
    let na = p.n;
    let k = r * na + j;
    let d = tg_backward(ga, tg_act[k], tg_head[r * 2u * na + na + j], tg_eps[k], tg_glogp[r]);
    tg_dhead[r * 2u * na + j] = d.x;
    tg_dhead[r * 2u * na + na + j] = d.y;
}
// #endif

// #if HEAD
@group(0) @binding(24) var<storage, read> hx: array<f32>;
@group(0) @binding(25) var<storage, read_write> hdx: array<f32>;
@group(0) @binding(26) var<storage, read> hx1: array<f32>;
@group(0) @binding(27) var<storage, read_write> hdx1: array<f32>;
@group(0) @binding(28) var<storage, read> hx2: array<f32>;
@group(0) @binding(29) var<storage, read_write> hdx2: array<f32>;
@group(0) @binding(30) var<storage, read> hx21: array<f32>;
@group(0) @binding(31) var<storage, read_write> hdx21: array<f32>;

// The head's input (its ReLU mask; job 3's B) of the member and batch.
fn hd_x(i: u32) -> f32 {
    if (hbatch == 1u) {
        if (member == 1u) { return hx21[i]; }
        return hx2[i];
    }
    if (member == 1u) { return hx1[i]; }
    return hx[i];
}

fn hd_store(i: u32, v: f32) {
    if (hbatch == 1u) {
        if (member == 1u) { hdx21[i] = v; } else { hdx2[i] = v; }
    } else if (member == 1u) {
        hdx1[i] = v;
    } else {
        hdx[i] = v;
    }
}

// Element i of the head's data gradient: naive_dot and finish of the head's dispatch (pu.j1b,
// its C row-major from element 0), the + 0 of its padded tiled k where it ran so (an x + 0 only
// turns −0 into +0), and the store it made.
fn hd_a(i: u32) -> f32 {
    let q = pu.j1b;
    let mm = i / q.c_sm;
    let nn = i % q.c_sm;
    var acc = 0.0;
    for (var kk = 0u; kk < q.k; kk = kk + 1u) {
        let ai = q.a_off + mm * q.a_sm + kk * q.a_sk;
        var a = 0.0;
        if (hbatch == 1u) { a = ld_a2(ai); } else { a = ld_a(ai); }
        acc = acc + a * ld_bias(q.b_off + nn * q.b_sn + kk * q.b_sk);
    }
    if (pu.splitb.z != 0u) {
        acc = acc + 0.0;
    }
    var v = q.alpha * acc;
    if ((q.flags & 4u) != 0u) {
        if (!(hd_x(q.mask_off + mm * q.c_sm + nn * q.c_sn) > 0.0)) { // NaN masks out too
            v = 0.0;
        }
    }
    if (hstore) {
        hd_store(i, v);
    }
    return v;
}
// #else
fn hd_x(i: u32) -> f32 { return 0.0; } // never called without HEAD
fn hd_a(i: u32) -> f32 { return 0.0; }
// #endif
fn hd_src(i: u32) -> f32 { if (i == NONE) { return 0.0; } return hd_a(i); }
fn hx_src(i: u32) -> f32 { if (i >= ONES) { return select(0.0, 1.0, i == ONES); } return hd_x(i); }

// The number of k ranges a product of k is summed in (see the top).
// RANGED says whether any job of the dispatch is ranged; flag bit 6 of the job's own parameters
// (p, a uniform value: the job's) whether this one is — a dual dispatch may hold both kinds
// (the backend's thin k groups range a head's weight gradient, not the layer's other products).
fn k_ranges(k: u32) -> u32 {
    return range_count(k, RANGED == 1u && (p.flags & 64u) != 0u);
}

fn naive_dot(mm: u32, nn: u32) -> f32 {
    let nr = k_ranges(p.k);
    let kr = (p.k + nr - 1u) / nr;
    var t = naive_range(mm, nn, 0u, min(p.k, kr));
    for (var r = 1u; r < nr; r = r + 1u) {
        t = t + naive_range(mm, nn, r * kr, min(p.k, (r + 1u) * kr));
    }
    return t;
}

fn naive_range(mm: u32, nn: u32, k0: u32, k1: u32) -> f32 {
    // Eight loads issued before the eight dependent adds (one accumulator, k in index order): the
    // loads' latency overlaps instead of serialising the chain (a k loop that a driver does not
    // unroll otherwise waits one memory latency per k).
    var acc = 0.0;
    var kk = k0;
    for (; kk + 8u <= k1; kk = kk + 8u) {
        let ai = p.a_off + mm * p.a_sm + kk * p.a_sk;
        let a0 = ld_a_j(ai);
        let a1 = ld_a_j(ai + p.a_sk);
        let a2 = ld_a_j(ai + 2u * p.a_sk);
        let a3 = ld_a_j(ai + 3u * p.a_sk);
        let a4 = ld_a_j(ai + 4u * p.a_sk);
        let a5 = ld_a_j(ai + 5u * p.a_sk);
        let a6 = ld_a_j(ai + 6u * p.a_sk);
        let a7 = ld_a_j(ai + 7u * p.a_sk);
        let b0 = load_b(nn, kk);
        let b1 = load_b(nn, kk + 1u);
        let b2 = load_b(nn, kk + 2u);
        let b3 = load_b(nn, kk + 3u);
        let b4 = load_b(nn, kk + 4u);
        let b5 = load_b(nn, kk + 5u);
        let b6 = load_b(nn, kk + 6u);
        let b7 = load_b(nn, kk + 7u);
        acc = acc + a0 * b0;
        acc = acc + a1 * b1;
        acc = acc + a2 * b2;
        acc = acc + a3 * b3;
        acc = acc + a4 * b4;
        acc = acc + a5 * b5;
        acc = acc + a6 * b6;
        acc = acc + a7 * b7;
    }
    for (; kk < k1; kk = kk + 1u) {
        acc = acc + ld_a_j(p.a_off + mm * p.a_sm + kk * p.a_sk) * load_b(nn, kk);
    }
    return acc;
}

@compute @workgroup_size(NX, NY)
fn dense_naive(@builtin(global_invocation_id) gid: vec3<u32>,
               @builtin(workgroup_id) wid: vec3<u32>,
               @builtin(local_invocation_id) lid3: vec3<u32>) {
    var nn = gid.x;
    var mm = gid.y;
    member = gid.z;
    if (idle(wid.x, wid.z)) {
        return;
    }
    if (DUAL == 1u) {
        let t = pick_job(wid.x);
        nn = t.x * NX + lid3.x;
        mm = t.y * NY + lid3.y;
        hstore = hstore && nn == 0u; // HEAD: one invocation per row loads the row's every A element
    }
    if (mm >= p.m || nn >= p.n) {
        return;
    }
    if (sums(wid.x)) {
        member = 0u;
        let acc0 = naive_dot(mm, nn);
        member = 1u;
        let acc1 = naive_dot(mm, nn);
        member = 0u;
        finish(mm, nn, acc0 + acc1);
        return;
    }
    finish(mm, nn, naive_dot(mm, nn));
}

// A's tile [kk][mm] (rows SA apart), element i stored by a_st(i, v). With AV it is an array of vec4s and an
// invocation's TM rows are adjacent (rows TM·ty + i), so the multiply loop reads them for one k in
// one load (half a vec4 at TM = 2, two at TM = 8) — the lanes of a warp share ty, so that load is a
// broadcast, which costs one shared-memory cycle however wide; without AV the rows are ty + i·TY,
// one scalar load each.
// #if AV
var<workgroup> a_tile4: array<vec4<f32>, KG * BK * SA / 4u>;
fn a_st(i: u32, v: f32) { a_tile4[(ga + i) / 4u][(ga + i) % 4u] = v; }
// #else
var<workgroup> a_tile: array<f32, KG * BK * SA>;
fn a_st(i: u32, v: f32) { a_tile[ga + i] = v; }
// #endif
// B's tile [kk][nn]; with BV an array of vec4s, an invocation's TN = 4 columns TN·tx + j one
// load per k (without BV columns tx + j·TX, one scalar load each).
// #if BV
var<workgroup> b_tile4: array<vec4<f32>, KG * BK * SB / 4u>;
fn b_put(i: u32, v: f32) { b_tile4[i / 4u][i % 4u] = v; }
fn part_ld(s: u32) -> vec4<f32> { return b_tile4[s]; }
// #else
var<workgroup> b_tile: array<f32, KG * BK * SB>;
fn b_put(i: u32, v: f32) { b_tile[i] = v; }
fn part_ld(s: u32) -> vec4<f32> { return vec4<f32>(b_tile[4u * s], b_tile[4u * s + 1u], b_tile[4u * s + 2u], b_tile[4u * s + 3u]); }
// #endif
fn b_st(i: u32, v: f32) { b_put(gb + i, v); }
// KG > 1: the partial sums of groups 1.. pass through the B tiles' memory once every tile is
// read, PARTS groups at a time (row i of invocation l of the group in slot j at vec4
// (j·NT + l)·TM + i; Tiling::check makes room for one).
const PARTS: u32 = max(1u, (KG * BK * BN) / (4u * NT * TM));
fn part_st(s: u32, v: vec4<f32>) {
    b_put(4u * s, v.x);
    b_put(4u * s + 1u, v.y);
    b_put(4u * s + 2u, v.z);
    b_put(4u * s + 3u, v.w);
}

// The register tile lives in named vec4 accumulators, row i of the invocation in acc_i (lane j =
// column j), never in an indexed array: with a dynamically indexed array a driver that does not
// unroll the loops keeps the tile in local memory (measured: ~0.1 TFLOP/s on an H200). TM ≤ 8 and
// TN ≤ 4 (Tiling::check); the `TM > i` / `TN > j` tests are constants.

// B(kk, tile_col(tx, j)) for the invocation's TN columns (lanes ≥ TN are 0 and never stored).
fn b_vec(kk: u32, tx: u32) -> vec4<f32> {
    // #if BV
    return b_tile4[(gb + kk * SB + TN * tx) / 4u];
    // #else
    let base = gb + kk * SB + tx;
    var v = vec4<f32>(b_tile[base], 0.0, 0.0, 0.0);
    if (TN > 1u) { v.y = b_tile[base + TX]; }
    if (TN > 2u) { v.z = b_tile[base + 2u * TX]; }
    if (TN > 3u) { v.w = b_tile[base + 3u * TX]; }
    return v;
    // #endif
}

// Column j of the invocation's register tile within the workgroup's tile.
fn tile_col(tx: u32, j: u32) -> u32 {
    if (BV == 1u) {
        return TN * tx + j;
    }
    return tx + j * TX;
}

// The invocation's (tx, ty) from its index. With DW, lid = 32w + 8a + b is tx = b + 8·(w mod
// TX/8), ty = a + 4·(w div TX/8): a warp covers 8 columns of invocations × 4 rows, so a k step's
// B load (8 distinct vec4s with BV) and A load (4 rows, adjacent with AV) are one shared-memory
// wavefront each; otherwise the warp is TX-major (lid = ty·TX + tx) as the workgroup's shape.
fn place(lid: u32) -> vec2<u32> {
    if (DW == 1u) {
        let w = lid / 32u;
        let gx = max(TX / 8u, 1u); // warps along x (the max keeps the constant nonzero when DW = 0)
        return vec2<u32>(lid % 8u + 8u * (w % gx), (lid / 8u) % 4u + 4u * (w / gx));
    }
    return vec2<u32>(lid % TX, lid / TX);
}

// Row i of the invocation's register tile within the workgroup's tile.
fn tile_row(ty: u32, i: u32) -> u32 {
    if (AV == 1u) {
        return TM * ty + i;
    }
    return ty + i * TY;
}

// Row i of the invocation: the epilogue for its TN columns.
fn finish_row(m0: u32, n0: u32, ty: u32, tx: u32, i: u32, v: vec4<f32>) {
    let gm = m0 + tile_row(ty, i);
    for (var j = 0u; j < TN; j = j + 1u) {
        let gn = n0 + tile_col(tx, j);
        if (gm < p.m && gn < p.n) {
            finish(gm, gn, v[j]);
        }
    }
}

// Staging, software-pipelined: each invocation loads its share of the next k tile (A element
// lid + NT·i for i < NA, B element lid + NT·i for i < NB; NA, NB ≤ 16, Tiling::check) from global
// memory into registers (four vec4 per matrix, the unused ones constant-false) while the current
// tile is multiplied, then stores it to workgroup memory after a barrier. Tile position e of A is
// (mm, kk) with kk fastest when A is read k-contiguous (coalesced either way), stored at
// a_tile[kk·SA + mm]; likewise for B.
const NA: u32 = (BM * BK + NT - 1u) / NT;
const NB: u32 = (BN * BK + NT - 1u) / NT;

fn a_pos(e: u32) -> vec2<u32> {
    if (a_kc()) { return vec2<u32>(e / BK, e % BK); }
    return vec2<u32>(e % BM, e / BM);
}

fn b_pos(e: u32) -> vec2<u32> {
    if (b_kc()) { return vec2<u32>(e / BK, e % BK); }
    return vec2<u32>(e % BN, e / BN);
}

// The element index of A(m0 + mm, k0 + kk) for share element i (NONE outside the matrix or the
// tile), and of B (ONES for the virtual ones column).
fn a_idx(m0: u32, k0: u32, lid: u32, i: u32) -> u32 {
    let e = lid + NT * i;
    let q = a_pos(e);
    let gm = m0 + q.x;
    let gk = k0 + q.y;
    if (i < NA && e < BM * BK && gm < p.m && gk < k_end) {
        return p.a_off + gm * p.a_sm + gk * p.a_sk;
    }
    return NONE;
}

fn b_idx(n0: u32, k0: u32, lid: u32, i: u32) -> u32 {
    let e = lid + NT * i;
    let q = b_pos(e);
    let gn = n0 + q.x;
    let gk = k0 + q.y;
    if (i < NB && e < BN * BK && gn < p.n && gk < k_end) {
        if (is_ones(gn)) {
            return ONES;
        }
        return p.b_off + gn * p.b_sn + gk * p.b_sk;
    }
    return NONE;
}

// One invocation's share of a k tile in flight: A elements 4q..4q+3 in aq, B's in bq.
struct Stage {
    a0: vec4<f32>, a1: vec4<f32>, a2: vec4<f32>, a3: vec4<f32>,
    b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>,
}

fn fetch_a(m0: u32, k0: u32, lid: u32, q: u32) -> vec4<f32> {
    let i = 4u * q;
    return ld_a4(vec4<u32>(a_idx(m0, k0, lid, i), a_idx(m0, k0, lid, i + 1u), a_idx(m0, k0, lid, i + 2u),
                           a_idx(m0, k0, lid, i + 3u)));
}

fn fetch_b(n0: u32, k0: u32, lid: u32, q: u32) -> vec4<f32> {
    let i = 4u * q;
    return ld_b4(vec4<u32>(b_idx(n0, k0, lid, i), b_idx(n0, k0, lid, i + 1u), b_idx(n0, k0, lid, i + 2u),
                           b_idx(n0, k0, lid, i + 3u)));
}

fn fetch(m0: u32, n0: u32, k0: u32, lid: u32) -> Stage {
    var s: Stage;
    s.a0 = fetch_a(m0, k0, lid, 0u);
    if (NA > 4u) { s.a1 = fetch_a(m0, k0, lid, 1u); }
    if (NA > 8u) { s.a2 = fetch_a(m0, k0, lid, 2u); }
    if (NA > 12u) { s.a3 = fetch_a(m0, k0, lid, 3u); }
    s.b0 = fetch_b(n0, k0, lid, 0u);
    if (NB > 4u) { s.b1 = fetch_b(n0, k0, lid, 1u); }
    if (NB > 8u) { s.b2 = fetch_b(n0, k0, lid, 2u); }
    if (NB > 12u) { s.b3 = fetch_b(n0, k0, lid, 3u); }
    return s;
}

fn put_a(lid: u32, q: u32, v: vec4<f32>) {
    for (var j = 0u; j < 4u; j = j + 1u) {
        let i = 4u * q + j;
        let e = lid + NT * i;
        if (i < NA && e < BM * BK) {
            let t = a_pos(e);
            a_st(t.y * SA + t.x, v[j]);
        }
    }
}

fn put_b(lid: u32, q: u32, v: vec4<f32>) {
    for (var j = 0u; j < 4u; j = j + 1u) {
        let i = 4u * q + j;
        let e = lid + NT * i;
        if (i < NB && e < BN * BK) {
            let t = b_pos(e);
            b_st(t.y * SB + t.x, v[j]);
        }
    }
}

fn put_tiles(lid: u32, s: Stage) {
    put_a(lid, 0u, s.a0);
    if (NA > 4u) { put_a(lid, 1u, s.a1); }
    if (NA > 8u) { put_a(lid, 2u, s.a2); }
    if (NA > 12u) { put_a(lid, 3u, s.a3); }
    put_b(lid, 0u, s.b0);
    if (NB > 4u) { put_b(lid, 1u, s.b1); }
    if (NB > 8u) { put_b(lid, 2u, s.b2); }
    if (NB > 12u) { put_b(lid, 3u, s.b3); }
}

// Row i of the invocation's register tile, as named accumulators (the KG = 1 range total).
struct Tile {
    a0: vec4<f32>, a1: vec4<f32>, a2: vec4<f32>, a3: vec4<f32>,
    a4: vec4<f32>, a5: vec4<f32>, a6: vec4<f32>, a7: vec4<f32>,
}

@compute @workgroup_size(TX, TY, KG)
fn dense_tiled(@builtin(workgroup_id) wid: vec3<u32>,
               @builtin(local_invocation_index) lid_wg: u32) {
    // The k group (KG > 1: grid z of the workgroup) and the invocation within it; with KG = 1
    // constants the compiler folds away (the kernel of before the k groups).
    let grp = select(lid_wg / NT, 0u, KG == 1u);
    let lid = select(lid_wg % NT, lid_wg, KG == 1u);
    var m0 = wid.y * BM;
    var n0 = wid.x * BN;
    member = wid.z;
    if (idle(wid.x, wid.z)) {
        return; // the whole workgroup: uniform
    }
    if (DUAL == 1u) {
        let t = pick_job(wid.x);
        n0 = t.x * BN;
        m0 = t.y * BM;
    }
    let g = place(lid);
    let tx = g.x;
    let ty = g.y;
    var acc0 = vec4<f32>(0.0);
    var acc1 = vec4<f32>(0.0);
    var acc2 = vec4<f32>(0.0);
    var acc3 = vec4<f32>(0.0);
    var acc4 = vec4<f32>(0.0);
    var acc5 = vec4<f32>(0.0);
    var acc6 = vec4<f32>(0.0);
    var acc7 = vec4<f32>(0.0);
    var k_lo = 0u; // this workgroup's k range [k_lo, k_hi)
    var k_hi = k_of(wid.x, wid.z);
    if (KSPLIT == 1u) {
        let r = wid.y / p.split_rows;
        k_range = r;
        m0 = (wid.y % p.split_rows) * BM;
        k_lo = r * p.split_k;
        k_hi = min(k_hi, k_lo + p.split_k);
    }
    // The k ranges (one unless RANGED): summed one after another (KG = 1, the running total in
    // `tot`), or one per k group at once (KG = KR; the partial sums added by group 0 below).
    let nr = k_ranges(k_hi);
    let kr = (k_hi - k_lo + nr - 1u) / nr;
    let num_k_tiles = (kr + BK - 1u) / BK; // per range
    let steps = select(nr, 1u, KG > 1u);
    // KG > 1, a DUAL job of one range (a head's data gradient, k = its outputs): the groups sum
    // KG row tiles of it instead, each its own (the job's tile is KG·BM rows: Tiling::job_rows).
    let spread = KG > 1u && DUAL == 1u && nr == 1u;
    if (spread) {
        m0 = m0 * KG + grp * BM;
    }
    let gr = select(grp, 0u, spread); // the range this group sums
    ga = grp * BK * SA;
    gb = grp * BK * SB;
    var tot: Tile;
    // SUM (with PAIR; TM = TN = 1, Tiling checked by the host): two passes, member 0 then
    // member 1, each its own accumulator; the output is acc₀ + acc₁ as in dense_naive.
    var sum0 = vec4<f32>(0.0);
    let summed = sums(wid.x);
    for (var mb = 0u; mb < select(1u, 2u, summed); mb = mb + 1u) {
    if (summed) {
        member = mb;
        acc0 = vec4<f32>(0.0);
        if (mb > 0u) {
            workgroupBarrier(); // member 0's last tile is read by everyone
        }
    }
    for (var r = 0u; r < steps; r = r + 1u) {
    let rs = k_lo + (r + gr) * kr; // this range's first k
    k_end = min(k_hi, rs + kr);
    if (r > 0u) {
        acc0 = vec4<f32>(0.0); acc1 = vec4<f32>(0.0); acc2 = vec4<f32>(0.0); acc3 = vec4<f32>(0.0);
        acc4 = vec4<f32>(0.0); acc5 = vec4<f32>(0.0); acc6 = vec4<f32>(0.0); acc7 = vec4<f32>(0.0);
        workgroupBarrier(); // every read of the previous range's last tile is done
    }
    var st = fetch(m0, n0, rs, lid);
    for (var t = 0u; t < num_k_tiles; t = t + 1u) {
        if (t > 0u) {
            workgroupBarrier(); // every read of the previous tile is done
        }
        put_tiles(lid, st);
        workgroupBarrier();
        if (t + 1u < num_k_tiles) {
            // The next tile's loads are in flight during this tile's multiply-adds.
            st = fetch(m0, n0, rs + (t + 1u) * BK, lid);
        }
        for (var kk = 0u; kk < BK; kk = kk + 1u) {
            // acc_i[j] += A(row i) · B(column j): per output one accumulator, k in order.
            let bv = b_vec(kk, tx);
            // #if AV
            let q = a_tile4[(ga + kk * SA + TM * ty) / 4u];
            if (TM == 2u) {
                let h = select(q.zw, q.xy, ty % 2u == 0u);
                acc0 = acc0 + h.x * bv;
                acc1 = acc1 + h.y * bv;
            } else {
                acc0 = acc0 + q.x * bv;
                acc1 = acc1 + q.y * bv;
                acc2 = acc2 + q.z * bv;
                acc3 = acc3 + q.w * bv;
                if (TM > 4u) {
                    let q2 = a_tile4[(ga + kk * SA + TM * ty) / 4u + 1u];
                    acc4 = acc4 + q2.x * bv;
                    acc5 = acc5 + q2.y * bv;
                    acc6 = acc6 + q2.z * bv;
                    acc7 = acc7 + q2.w * bv;
                }
            }
            // #else
            let ab = ga + kk * SA + ty;
            acc0 = acc0 + a_tile[ab] * bv;
            if (TM > 1u) { acc1 = acc1 + a_tile[ab + TY] * bv; }
            if (TM > 2u) { acc2 = acc2 + a_tile[ab + 2u * TY] * bv; }
            if (TM > 3u) { acc3 = acc3 + a_tile[ab + 3u * TY] * bv; }
            if (TM > 4u) { acc4 = acc4 + a_tile[ab + 4u * TY] * bv; }
            if (TM > 5u) { acc5 = acc5 + a_tile[ab + 5u * TY] * bv; }
            if (TM > 6u) { acc6 = acc6 + a_tile[ab + 6u * TY] * bv; }
            if (TM > 7u) { acc7 = acc7 + a_tile[ab + 7u * TY] * bv; }
            // #endif
        }
    }
    if (KG == 1u && nr > 1u) {
        if (r == 0u) {
            tot.a0 = acc0; tot.a1 = acc1; tot.a2 = acc2; tot.a3 = acc3;
            tot.a4 = acc4; tot.a5 = acc5; tot.a6 = acc6; tot.a7 = acc7;
        } else {
            tot.a0 = tot.a0 + acc0;
            if (TM > 1u) { tot.a1 = tot.a1 + acc1; }
            if (TM > 2u) { tot.a2 = tot.a2 + acc2; }
            if (TM > 3u) { tot.a3 = tot.a3 + acc3; }
            if (TM > 4u) { tot.a4 = tot.a4 + acc4; }
            if (TM > 5u) { tot.a5 = tot.a5 + acc5; }
            if (TM > 6u) { tot.a6 = tot.a6 + acc6; }
            if (TM > 7u) { tot.a7 = tot.a7 + acc7; }
        }
    }
    }
    if (KG == 1u && nr > 1u) {
        acc0 = tot.a0; acc1 = tot.a1; acc2 = tot.a2; acc3 = tot.a3;
        acc4 = tot.a4; acc5 = tot.a5; acc6 = tot.a6; acc7 = tot.a7;
    }
    if (KG > 1u) {
        // Group g ≥ 1's range sums to the B tiles' memory, PARTS groups at a time, and group 0
        // adds them in range order.
        for (var h0 = 1u; h0 < nr; h0 = h0 + PARTS) {
        workgroupBarrier(); // every group's last tile (and the previous parts) is read
        if (grp >= h0 && grp < min(nr, h0 + PARTS)) {
            let s = ((grp - h0) * NT + lid) * TM;
            part_st(s, acc0);
            if (TM > 1u) { part_st(s + 1u, acc1); }
            if (TM > 2u) { part_st(s + 2u, acc2); }
            if (TM > 3u) { part_st(s + 3u, acc3); }
            if (TM > 4u) { part_st(s + 4u, acc4); }
            if (TM > 5u) { part_st(s + 5u, acc5); }
            if (TM > 6u) { part_st(s + 6u, acc6); }
            if (TM > 7u) { part_st(s + 7u, acc7); }
        }
        workgroupBarrier();
        if (grp == 0u) {
            for (var h = h0; h < min(nr, h0 + PARTS); h = h + 1u) {
                let s = ((h - h0) * NT + lid) * TM;
                acc0 = acc0 + part_ld(s);
                if (TM > 1u) { acc1 = acc1 + part_ld(s + 1u); }
                if (TM > 2u) { acc2 = acc2 + part_ld(s + 2u); }
                if (TM > 3u) { acc3 = acc3 + part_ld(s + 3u); }
                if (TM > 4u) { acc4 = acc4 + part_ld(s + 4u); }
                if (TM > 5u) { acc5 = acc5 + part_ld(s + 5u); }
                if (TM > 6u) { acc6 = acc6 + part_ld(s + 6u); }
                if (TM > 7u) { acc7 = acc7 + part_ld(s + 7u); }
            }
        }
        }
    }
    if (summed && mb == 0u) {
        sum0 = acc0;
    }
    }
    if (summed) {
        member = 0u;
        acc0 = sum0 + acc0;
    }
    if (grp != 0u && !spread) {
        return; // (KG > 1) group 0 holds the sums
    }
    finish_row(m0, n0, ty, tx, 0u, acc0);
    if (TM > 1u) { finish_row(m0, n0, ty, tx, 1u, acc1); }
    if (TM > 2u) { finish_row(m0, n0, ty, tx, 2u, acc2); }
    if (TM > 3u) { finish_row(m0, n0, ty, tx, 3u, acc3); }
    if (TM > 4u) { finish_row(m0, n0, ty, tx, 4u, acc4); }
    if (TM > 5u) { finish_row(m0, n0, ty, tx, 5u, acc5); }
    if (TM > 6u) { finish_row(m0, n0, ty, tx, 6u, acc6); }
    if (TM > 7u) { finish_row(m0, n0, ty, tx, 7u, acc7); }
}

// The second pass of a k-split product (see the top): output i = mm·n + nn of member gid.z is
// slab 0 + slab 1 + … in range order, then the single dispatch's epilogue.
@compute @workgroup_size(64)
fn dense_ksum(@builtin(global_invocation_id) gid: vec3<u32>) {
    member = gid.z;
    let i = gid.x;
    if (i >= p.m * p.n) {
        return;
    }
    var v = 0.0;
    for (var r = 0u; r < p.split_k; r = r + 1u) {
        v = v + ld_a(p.a_off + r * p.m * p.n + i);
    }
    finish(i / p.n, i % p.n, v);
}
