// Fused MLP forward: every layer of an MLP in ONE dispatch, a tile of R rows kept in workgroup
// memory from layer to layer (the FullyFusedMLP idea of tiny-cuda-nn), for one or several
// parameter sets at once. Workgroup (x, y) evaluates rows [x·R, x·R + R) with parameter set y.
//
// Semantics, per set s and row r < rows: h_0 = x[r], h_{l+1} = act_l(h_l · W_lᵀ + b_l), ReLU on
// hidden layers, identity on the last; (W_l, b_l) in the flat layout of src/backend/mod.rs
// starting at the set's element offset in its parameter binding. Every output is ONE accumulator
// summing k = 0, 1, … in index order from 0, with the bias added after the sum: the order of
// dense.wgsl's kernels, so the result equals a chain of dense dispatches (bitwise wherever the
// compiler contracts a·b + c the same way in both).
//
// Parameters: set s reads binding p{sel(s)} (p0..p3) at element offset offs[s] — so K sets held
// contiguously (the snapshot ring) plus the current target in its own buffer take two bindings.
//
// Outputs (u.mode):
//   0 "sets": only the last layer, set s → o0[out_off + (s·rows + r)·width + j] (the averaged
//     targets then combine the K values per row in set order, see elementwise.wgsl)
//   1 "tape": every layer l of set s → buffer o[s·n_layers + l] at [r·width_l + j] (s < 2,
//     n_layers ≤ 4): the activations a backward pass needs.
//
// Shapes: hidden widths (and a last layer wider than THIN) at most HMAX; any input width (the
// input tile is streamed BK columns at a time). Threads: NT = 256, viewed as 64 column groups ×
// 4 row groups; thread (cg, rg) owns rows rg + 4i (i < TR) and columns cg + 64j (j < TC) of a
// layer's output, accumulating them in registers while BK-deep weight tiles are staged through
// workgroup memory. A last layer of at most THIN outputs (a value head, a policy head) uses one
// invocation per (row, output) instead.

const NT: u32 = 256u;
const R: u32 = 16u;      // @spec rows per workgroup (a multiple of 4)
const HMAX: u32 = 256u;  // @spec widest hidden layer (a multiple of 64)
const BK: u32 = 8u;      // @spec k depth of a staged weight tile
const THIN: u32 = 32u;   // @spec last layers up to this width: one invocation per output
const TC: u32 = HMAX / 64u;
const TR: u32 = R / 4u;

struct MlpParams {
    rows: u32,
    n_layers: u32,
    n_sets: u32,
    mode: u32,
    out_off: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    sizes: array<vec4<u32>, 2>, // sizes[0 ..= n_layers]
    sel: array<vec4<u32>, 2>,   // 2 bits per set, 16 sets per word: which of p0..p3
    offs: array<vec4<u32>, 10>, // element offset of each set's parameters (≤ 40 sets)
}

@group(0) @binding(0) var<uniform> u: MlpParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> p0: array<f32>;
@group(0) @binding(3) var<storage, read> p1: array<f32>;
@group(0) @binding(4) var<storage, read> p2: array<f32>;
@group(0) @binding(5) var<storage, read> p3: array<f32>;
@group(0) @binding(6) var<storage, read_write> o0: array<f32>;
@group(0) @binding(7) var<storage, read_write> o1: array<f32>;
@group(0) @binding(8) var<storage, read_write> o2: array<f32>;
@group(0) @binding(9) var<storage, read_write> o3: array<f32>;
@group(0) @binding(10) var<storage, read_write> o4: array<f32>;
@group(0) @binding(11) var<storage, read_write> o5: array<f32>;
@group(0) @binding(12) var<storage, read_write> o6: array<f32>;
@group(0) @binding(13) var<storage, read_write> o7: array<f32>;

var<workgroup> hs: array<f32, R * HMAX>; // the current layer's input activations [row][col]
var<workgroup> ws: array<f32, BK * HMAX>; // a weight tile [kk][out]
var<workgroup> xs: array<f32, BK * R>;    // a tile of the network input [kk][row]

fn size_of(i: u32) -> u32 {
    return u.sizes[i / 4u][i % 4u];
}

fn sel_of(s: u32) -> u32 {
    let w = s / 16u;
    return (u.sel[w / 4u][w % 4u] >> (2u * (s % 16u))) & 3u;
}

fn off_of(s: u32) -> u32 {
    return u.offs[s / 4u][s % 4u];
}

fn load_p(sel: u32, i: u32) -> f32 {
    switch sel {
        case 0u: { return p0[i]; }
        case 1u: { return p1[i]; }
        case 2u: { return p2[i]; }
        default: { return p3[i]; }
    }
}

fn store_o(j: u32, i: u32, v: f32) {
    switch j {
        case 0u: { o0[i] = v; }
        case 1u: { o1[i] = v; }
        case 2u: { o2[i] = v; }
        case 3u: { o3[i] = v; }
        case 4u: { o4[i] = v; }
        case 5u: { o5[i] = v; }
        case 6u: { o6[i] = v; }
        default: { o7[i] = v; }
    }
}

// Output (row, j) of layer l (width `width`) of set s, as u.mode says.
fn emit(s: u32, l: u32, row: u32, j: u32, width: u32, v: f32) {
    if (u.mode == 0u) {
        if (l + 1u == u.n_layers) {
            o0[u.out_off + (s * u.rows + row) * width + j] = v;
        }
    } else {
        store_o(s * u.n_layers + l, row * width + j, v);
    }
}

// Layer input (row rg + 4i, column k0 + kk) of the tile: the staged network input on layer 0,
// else the previous layer's activations.
fn in_at(l: u32, kk: u32, k0: u32, i: u32, rg: u32) -> f32 {
    if (l == 0u) {
        return xs[kk * R + rg + 4u * i];
    }
    return hs[(rg + 4u * i) * HMAX + k0 + kk];
}

// Row rg + 4i of a layer's output tile: bias, ReLU on hidden layers, into hs and out.
fn finish_row(s: u32, l: u32, r0: u32, rg: u32, cg: u32, i: u32, nout: u32, boff: u32, last: bool,
              acc: vec4<f32>) {
    let r = rg + 4u * i;
    let sel = sel_of(s);
    for (var j = 0u; j < TC; j = j + 1u) {
        let o = cg + 64u * j;
        if (o < nout) {
            var v = acc[j] + load_p(sel, boff + o);
            if (!last) {
                v = max(v, 0.0);
                hs[r * HMAX + o] = v;
            }
            if (r0 + r < u.rows) {
                emit(s, l, r0 + r, o, nout, v);
            }
        }
    }
}

@compute @workgroup_size(NT)
fn mlp_forward(@builtin(workgroup_id) wid: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let r0 = wid.x * R;
    let s = wid.y;
    let sel = sel_of(s);
    let cg = lid % 64u;
    let rg = lid / 64u;
    let nl = u.n_layers;
    var off = off_of(s); // W_l of the current layer
    for (var l = 0u; l < nl; l = l + 1u) {
        let kin = size_of(l);
        let nout = size_of(l + 1u);
        let last = l + 1u == nl;
        let boff = off + nout * kin;
        if (last && nout <= THIN) {
            // One invocation per (row, output): a plain dot product in k order. W (row-major
            // [j][k], contiguous) is staged into ws first when it fits.
            let staged = l > 0u && nout * kin <= BK * HMAX;
            if (staged) {
                for (var e = lid; e < nout * kin; e = e + NT) {
                    ws[e] = load_p(sel, off + e);
                }
                workgroupBarrier();
            }
            for (var e = lid; e < R * nout; e = e + NT) {
                let r = e / nout;
                let j = e % nout;
                if (r0 + r < u.rows) {
                    var acc = 0.0;
                    if (l == 0u) {
                        for (var k = 0u; k < kin; k = k + 1u) {
                            acc = acc + x[(r0 + r) * kin + k] * load_p(sel, off + j * kin + k);
                        }
                    } else if (staged) {
                        for (var k = 0u; k < kin; k = k + 1u) {
                            acc = acc + hs[r * HMAX + k] * ws[j * kin + k];
                        }
                    } else {
                        for (var k = 0u; k < kin; k = k + 1u) {
                            acc = acc + hs[r * HMAX + k] * load_p(sel, off + j * kin + k);
                        }
                    }
                    emit(s, l, r0 + r, j, nout, acc + load_p(sel, boff + j));
                }
            }
        } else {
            // The register tile in named vec4 accumulators (row rg + 4i in acc_i, lane j = column
            // cg + 64j), never an indexed array (see dense.wgsl); TR ≤ 8, TC ≤ 4 (mlp_plan).
            var acc0 = vec4<f32>(0.0);
            var acc1 = vec4<f32>(0.0);
            var acc2 = vec4<f32>(0.0);
            var acc3 = vec4<f32>(0.0);
            var acc4 = vec4<f32>(0.0);
            var acc5 = vec4<f32>(0.0);
            var acc6 = vec4<f32>(0.0);
            var acc7 = vec4<f32>(0.0);
            for (var k0 = 0u; k0 < kin; k0 = k0 + BK) {
                // Stage W[o, k0 + kk] (k-contiguous reads) and, on layer 0, the input tile.
                for (var e = lid; e < HMAX * BK; e = e + NT) {
                    let o = e / BK;
                    let kk = e % BK;
                    var v = 0.0;
                    if (o < nout && k0 + kk < kin) {
                        v = load_p(sel, off + o * kin + k0 + kk);
                    }
                    ws[kk * HMAX + o] = v;
                }
                if (l == 0u) {
                    for (var e = lid; e < R * BK; e = e + NT) {
                        let r = e / BK;
                        let kk = e % BK;
                        var v = 0.0;
                        if (r0 + r < u.rows && k0 + kk < kin) {
                            v = x[(r0 + r) * kin + k0 + kk];
                        }
                        xs[kk * R + r] = v;
                    }
                }
                workgroupBarrier();
                let kmax = min(BK, kin - k0);
                for (var kk = 0u; kk < kmax; kk = kk + 1u) {
                    let wb = kk * HMAX + cg;
                    var wv = vec4<f32>(ws[wb], 0.0, 0.0, 0.0);
                    if (TC > 1u) { wv.y = ws[wb + 64u]; }
                    if (TC > 2u) { wv.z = ws[wb + 128u]; }
                    if (TC > 3u) { wv.w = ws[wb + 192u]; }
                    acc0 = acc0 + in_at(l, kk, k0, 0u, rg) * wv;
                    if (TR > 1u) { acc1 = acc1 + in_at(l, kk, k0, 1u, rg) * wv; }
                    if (TR > 2u) { acc2 = acc2 + in_at(l, kk, k0, 2u, rg) * wv; }
                    if (TR > 3u) { acc3 = acc3 + in_at(l, kk, k0, 3u, rg) * wv; }
                    if (TR > 4u) { acc4 = acc4 + in_at(l, kk, k0, 4u, rg) * wv; }
                    if (TR > 5u) { acc5 = acc5 + in_at(l, kk, k0, 5u, rg) * wv; }
                    if (TR > 6u) { acc6 = acc6 + in_at(l, kk, k0, 6u, rg) * wv; }
                    if (TR > 7u) { acc7 = acc7 + in_at(l, kk, k0, 7u, rg) * wv; }
                }
                workgroupBarrier();
            }
            // Epilogue: bias after the sum, ReLU on hidden layers; then the outputs become the
            // next layer's input tile (every read of hs is behind the barrier above).
            finish_row(s, l, r0, rg, cg, 0u, nout, boff, last, acc0);
            if (TR > 1u) { finish_row(s, l, r0, rg, cg, 1u, nout, boff, last, acc1); }
            if (TR > 2u) { finish_row(s, l, r0, rg, cg, 2u, nout, boff, last, acc2); }
            if (TR > 3u) { finish_row(s, l, r0, rg, cg, 3u, nout, boff, last, acc3); }
            if (TR > 4u) { finish_row(s, l, r0, rg, cg, 4u, nout, boff, last, acc4); }
            if (TR > 5u) { finish_row(s, l, r0, rg, cg, 5u, nout, boff, last, acc5); }
            if (TR > 6u) { finish_row(s, l, r0, rg, cg, 6u, nout, boff, last, acc6); }
            if (TR > 7u) { finish_row(s, l, r0, rg, cg, 7u, nout, boff, last, acc7); }
            workgroupBarrier();
        }
        off = boff + nout;
    }
}
