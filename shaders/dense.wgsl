// Dense layer / general strided matrix product, fused with bias, accumulation and activation:
//
//     C[m, n] = act( alpha · Σ_k A(m, k) · B(n, k)  +  bias[n]  +  beta · C[m, n] ) · mask(m, n)
//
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
//                memory, each invocation accumulating a TM×TN register tile (rows ty + i·TY,
//                columns tx + j·TX, so neighbouring invocations touch neighbouring columns).
//
// Specialisation: the `// @spec` constants below are rewritten when the pipeline is built
// (src/gpu/shaders.rs); the defaults make this file valid WGSL on its own.

const ACT: u32 = 0u;   // @spec activation: 0 identity, 1 ReLU
const BM: u32 = 64u;   // @spec tile rows (M) per workgroup
const BN: u32 = 64u;   // @spec tile columns (N) per workgroup
const BK: u32 = 16u;   // @spec k depth of a staged tile
const TM: u32 = 4u;    // @spec register-tile rows per invocation
const TN: u32 = 4u;    // @spec register-tile columns per invocation
const A_KC: u32 = 1u;  // @spec 1: load A tiles k-fastest (a_sk = 1), 0: m-fastest (a_sm = 1)
const B_KC: u32 = 1u;  // @spec 1: load B tiles k-fastest (b_sk = 1), 0: n-fastest (b_sn = 1)
const NX: u32 = 16u;   // @spec dense_naive workgroup width (n)
const NY: u32 = 16u;   // @spec dense_naive workgroup height (m)

const TX: u32 = BN / TN; // invocations along n
const TY: u32 = BM / TM; // invocations along m
const NT: u32 = TX * TY; // invocations per workgroup

struct DenseParams {
    m: u32, n: u32, k: u32,
    flags: u32,   // bit 0: add bias, bit 1: accumulate (read C, beta), bit 2: ReLU mask
    a_off: u32, a_sm: u32, a_sk: u32,
    b_off: u32, b_sn: u32, b_sk: u32,
    c_off: u32, c_sm: u32, c_sn: u32,
    bias_off: u32,
    alpha: f32,
    beta: f32,
    mask_off: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: DenseParams;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;
@group(0) @binding(5) var<storage, read> mask: array<f32>;

fn activate(x: f32) -> f32 {
    if (ACT == 1u) {
        return max(x, 0.0);
    }
    return x;
}

// The epilogue shared by both kernels: scale, bias, accumulation, activation, store.
fn finish(mm: u32, nn: u32, dot: f32) {
    var v = p.alpha * dot;
    if ((p.flags & 1u) != 0u) {
        v = v + bias[p.bias_off + nn];
    }
    let ci = p.c_off + mm * p.c_sm + nn * p.c_sn;
    if ((p.flags & 2u) != 0u) {
        v = v + p.beta * c[ci];
    }
    v = activate(v);
    if ((p.flags & 4u) != 0u) {
        if (!(mask[p.mask_off + mm * p.c_sm + nn * p.c_sn] > 0.0)) { // NaN masks out too
            v = 0.0;
        }
    }
    c[ci] = v;
}

@compute @workgroup_size(NX, NY)
fn dense_naive(@builtin(global_invocation_id) gid: vec3<u32>) {
    let nn = gid.x;
    let mm = gid.y;
    if (mm >= p.m || nn >= p.n) {
        return;
    }
    var acc = 0.0;
    for (var kk = 0u; kk < p.k; kk = kk + 1u) {
        acc = acc + a[p.a_off + mm * p.a_sm + kk * p.a_sk] * b[p.b_off + nn * p.b_sn + kk * p.b_sk];
    }
    finish(mm, nn, acc);
}

var<workgroup> a_tile: array<f32, BK * BM>; // [kk][mm]
var<workgroup> b_tile: array<f32, BK * BN>; // [kk][nn]

@compute @workgroup_size(TX, TY)
fn dense_tiled(@builtin(workgroup_id) wid: vec3<u32>,
               @builtin(local_invocation_id) lid3: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let m0 = wid.y * BM;
    let n0 = wid.x * BN;
    let tx = lid3.x;
    let ty = lid3.y;
    var acc: array<f32, TM * TN>;
    for (var i = 0u; i < TM * TN; i = i + 1u) {
        acc[i] = 0.0;
    }
    var a_reg: array<f32, TM>;
    var b_reg: array<f32, TN>;
    let num_k_tiles = (p.k + BK - 1u) / BK;
    for (var t = 0u; t < num_k_tiles; t = t + 1u) {
        let k0 = t * BK;
        // Stage A(m0.., k0..) and B(n0.., k0..) (zero outside the matrices).
        for (var e = lid; e < BM * BK; e = e + NT) {
            var mm: u32;
            var kk: u32;
            if (A_KC == 1u) { mm = e / BK; kk = e % BK; } else { kk = e / BM; mm = e % BM; }
            let gm = m0 + mm;
            let gk = k0 + kk;
            var v = 0.0;
            if (gm < p.m && gk < p.k) {
                v = a[p.a_off + gm * p.a_sm + gk * p.a_sk];
            }
            a_tile[kk * BM + mm] = v;
        }
        for (var e = lid; e < BN * BK; e = e + NT) {
            var nn: u32;
            var kk: u32;
            if (B_KC == 1u) { nn = e / BK; kk = e % BK; } else { kk = e / BN; nn = e % BN; }
            let gn = n0 + nn;
            let gk = k0 + kk;
            var v = 0.0;
            if (gn < p.n && gk < p.k) {
                v = b[p.b_off + gn * p.b_sn + gk * p.b_sk];
            }
            b_tile[kk * BN + nn] = v;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk = kk + 1u) {
            for (var i = 0u; i < TM; i = i + 1u) {
                a_reg[i] = a_tile[kk * BM + ty + i * TY];
            }
            for (var j = 0u; j < TN; j = j + 1u) {
                b_reg[j] = b_tile[kk * BN + tx + j * TX];
            }
            for (var i = 0u; i < TM; i = i + 1u) {
                for (var j = 0u; j < TN; j = j + 1u) {
                    acc[i * TN + j] = acc[i * TN + j] + a_reg[i] * b_reg[j];
                }
            }
        }
        workgroupBarrier();
    }
    for (var i = 0u; i < TM; i = i + 1u) {
        let gm = m0 + ty + i * TY;
        for (var j = 0u; j < TN; j = j + 1u) {
            let gn = n0 + tx + j * TX;
            if (gm < p.m && gn < p.n) {
                finish(gm, gn, acc[i * TN + j]);
            }
        }
    }
}
