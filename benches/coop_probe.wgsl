// Tensor-core probe (benches/coop_probe.rs; not part of the trainer): Y[M×N] = X[M×K] · Wᵀ, W
// [N×K], all row-major — a layer forward without bias — through wgpu 30's experimental cooperative
// matrices, 16×16×16 with float16 inputs and float32 accumulators, the only tensor-core form the
// H100's driver offers wgpu. It measures what a float16 precision mode could gain at the learner's
// shapes, against dense.wgsl's float32 FMAs on the same card.
//
//   f16_*  X and W already in float16 storage; each subgroup loads its 16×16 operand tiles
//          straight from global memory (the best case: no conversion anywhere).
//   f32_*  X and W in float32 storage, as the learner holds them: the workgroup stages each
//          16-deep slice of its rows of X and its rows of W into workgroup memory as float16,
//          then multiplies from there (what a float16 mode over today's buffers would do).
//
// A workgroup is one subgroup of 32 invocations; `*_1x1` computes one 16×16 output tile, `*_2x2`
// a 32×32 block (four accumulators, each X and W tile loaded once for two products). Workgroup
// (x, y) owns columns from x·16·T and rows from y·16·T. M, N and K must be multiples of the block
// (the probe only runs such shapes). coopLoadT / coopStoreT read and write row-major memory
// (naga: row_major = true); coopLoad column-major, which is how Wᵀ (k × n, column stride K) is read.
// A store's offset and stride are `let`s: naga 30's WGSL front end does not emit the argument
// expressions of `coopStore` before the store, and its SPIR-V writer then panics ("Expression
// [n] is not cached") on an inline `d.n` (seen on the H200; gpu_shaders_validate now writes the
// SPIR-V of these shaders, so it fails here, without a GPU).
// The 2×2 kernels spell their four stores out rather than share a function: whether a driver
// takes cooperative matrices as function arguments is one more thing a single card call would
// have to find out.

enable f16;
enable wgpu_cooperative_matrix;

struct Dims {
    m: u32,
    n: u32,
    k: u32,
    pad: u32,
}

@group(0) @binding(0) var<uniform> d: Dims;
@group(0) @binding(1) var<storage, read> xh: array<f16>;
@group(0) @binding(2) var<storage, read> wh: array<f16>;
@group(0) @binding(3) var<storage, read> xf: array<f32>;
@group(0) @binding(4) var<storage, read> wf: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

// The staged slices of the f32_* kernels: 32 rows of X and 32 rows of W, 16 deep, as float16.
var<workgroup> sx: array<f16, 512>;
var<workgroup> sw: array<f16, 512>;

@compute @workgroup_size(32)
fn f16_1x1(@builtin(workgroup_id) g: vec3<u32>) {
    let m0 = g.y * 16u;
    let n0 = g.x * 16u;
    var c = coop_mat16x16<f32, C>();
    for (var k0 = 0u; k0 < d.k; k0 += 16u) {
        let a = coopLoadT<coop_mat16x16<f16, A>>(&xh[m0 * d.k + k0], d.k);
        let b = coopLoad<coop_mat16x16<f16, B>>(&wh[n0 * d.k + k0], d.k);
        c = coopMultiplyAdd(a, b, c);
    }
    let n = d.n;
    let o = m0 * n + n0;
    coopStoreT(c, &y[o], n);
}

@compute @workgroup_size(32)
fn f16_2x2(@builtin(workgroup_id) g: vec3<u32>) {
    let m0 = g.y * 32u;
    let n0 = g.x * 32u;
    var c00 = coop_mat16x16<f32, C>();
    var c01 = coop_mat16x16<f32, C>();
    var c10 = coop_mat16x16<f32, C>();
    var c11 = coop_mat16x16<f32, C>();
    for (var k0 = 0u; k0 < d.k; k0 += 16u) {
        let a0 = coopLoadT<coop_mat16x16<f16, A>>(&xh[m0 * d.k + k0], d.k);
        let a1 = coopLoadT<coop_mat16x16<f16, A>>(&xh[(m0 + 16u) * d.k + k0], d.k);
        let b0 = coopLoad<coop_mat16x16<f16, B>>(&wh[n0 * d.k + k0], d.k);
        let b1 = coopLoad<coop_mat16x16<f16, B>>(&wh[(n0 + 16u) * d.k + k0], d.k);
        c00 = coopMultiplyAdd(a0, b0, c00);
        c01 = coopMultiplyAdd(a0, b1, c01);
        c10 = coopMultiplyAdd(a1, b0, c10);
        c11 = coopMultiplyAdd(a1, b1, c11);
    }
    let n = d.n;
    let o00 = m0 * n + n0;
    let o01 = o00 + 16u;
    let o10 = o00 + 16u * n;
    let o11 = o10 + 16u;
    coopStoreT(c00, &y[o00], n);
    coopStoreT(c01, &y[o01], n);
    coopStoreT(c10, &y[o10], n);
    coopStoreT(c11, &y[o11], n);
}

// Stage rows [m0, m0 + rows) of X and [n0, n0 + rows) of W, columns [k0, k0 + 16), as float16:
// element (r, kk) at r·16 + kk. 32 invocations, 16 elements each at rows = 32.
fn stage(lid: u32, m0: u32, n0: u32, k0: u32, rows: u32) {
    for (var e = lid; e < rows * 16u; e += 32u) {
        let r = e / 16u;
        let kk = e % 16u;
        sx[e] = f16(xf[(m0 + r) * d.k + k0 + kk]);
        sw[e] = f16(wf[(n0 + r) * d.k + k0 + kk]);
    }
}

@compute @workgroup_size(32)
fn f32_1x1(@builtin(workgroup_id) g: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let m0 = g.y * 16u;
    let n0 = g.x * 16u;
    var c = coop_mat16x16<f32, C>();
    for (var k0 = 0u; k0 < d.k; k0 += 16u) {
        stage(lid, m0, n0, k0, 16u);
        workgroupBarrier();
        let a = coopLoadT<coop_mat16x16<f16, A>>(&sx[0], 16u);
        let b = coopLoad<coop_mat16x16<f16, B>>(&sw[0], 16u);
        c = coopMultiplyAdd(a, b, c);
        workgroupBarrier();
    }
    let n = d.n;
    let o = m0 * n + n0;
    coopStoreT(c, &y[o], n);
}

@compute @workgroup_size(32)
fn f32_2x2(@builtin(workgroup_id) g: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let m0 = g.y * 32u;
    let n0 = g.x * 32u;
    var c00 = coop_mat16x16<f32, C>();
    var c01 = coop_mat16x16<f32, C>();
    var c10 = coop_mat16x16<f32, C>();
    var c11 = coop_mat16x16<f32, C>();
    for (var k0 = 0u; k0 < d.k; k0 += 16u) {
        stage(lid, m0, n0, k0, 32u);
        workgroupBarrier();
        let a0 = coopLoadT<coop_mat16x16<f16, A>>(&sx[0], 16u);
        let a1 = coopLoadT<coop_mat16x16<f16, A>>(&sx[256], 16u);
        let b0 = coopLoad<coop_mat16x16<f16, B>>(&sw[0], 16u);
        let b1 = coopLoad<coop_mat16x16<f16, B>>(&sw[256], 16u);
        c00 = coopMultiplyAdd(a0, b0, c00);
        c01 = coopMultiplyAdd(a0, b1, c01);
        c10 = coopMultiplyAdd(a1, b0, c10);
        c11 = coopMultiplyAdd(a1, b1, c11);
        workgroupBarrier();
    }
    let n = d.n;
    let o00 = m0 * n + n0;
    let o01 = o00 + 16u;
    let o10 = o00 + 16u * n;
    let o11 = o10 + 16u;
    coopStoreT(c00, &y[o00], n);
    coopStoreT(c01, &y[o01], n);
    coopStoreT(c10, &y[o10], n);
    coopStoreT(c11, &y[o11], n);
}
