// Fused MLP forward: every layer of an MLP in ONE dispatch, a tile of R rows kept in workgroup
// memory from layer to layer (the FullyFusedMLP idea of tiny-cuda-nn), for several parameter sets
// — of up to four independent networks ("jobs") — at once. Workgroup (x, y) evaluates rows
// [x·R, x·R + R) with parameter set y. Independent forwards of a gradient step share one dispatch
// (the backend merges them), so the GPU runs them side by side instead of one after another.
//
// Semantics, per set s (of job j) and row r < rows: h_0 = x_j[r], h_{l+1} = act_l(h_l · W_lᵀ + b_l),
// ReLU on hidden layers, identity on the last; (W_l, b_l) in the flat layout of src/backend/mod.rs
// starting at the set's element offset in its parameter binding. Every output is ONE accumulator
// summing k = 0, 1, … in index order from 0, with the bias added after the sum: the order of
// dense.wgsl's kernels, so the result equals a chain of dense dispatches (bitwise wherever the
// compiler contracts a·b + c the same way in both), whatever the tiling and whatever else shares
// the dispatch.
//
// Jobs share the number of layers and the hidden widths; each has its own input binding (x0..x2)
// and input width, its last-layer width and its output mode:
//   0 "sets": only the last layer, set s → o_b[out_off + (i·rows + r)·width + j], i = s − the job's
//     first set, b its output binding (the averaged targets then combine the K values per row in
//     set order, see elementwise.wgsl)
//   1 "tape": every layer l of set s → o_{b + i·n_layers + l} at [r·width_l + j]: the activations
//     a backward pass needs.
// Parameters: set s reads binding p{sel(s)} (p0..p7) at element offset offs[s] — so K sets held
// contiguously (the snapshot ring) plus the current target in its own buffer take two bindings.
//
// Shapes: hidden widths (and a last layer wider than THIN) at most HMAX; any input width (the
// input is streamed BK columns at a time). Threads: NT = 256, viewed as 64 column groups × 4 row
// groups; thread (cg, rg) owns rows rg + 4i (i < TR) and the TC adjacent columns TC·cg + j
// (j < TC; HMAX is 64, 128 or 256) of a layer's output, accumulating them in registers while
// BK-deep weight tiles are staged through workgroup memory, which it reads as one vec4 per k,
// and reading each of its rows' activations four k at a time (HV; `mac4`). Which threads form a
// warp decides what one shared-memory load costs (a wavefront per 128 distinct bytes; equal
// addresses are broadcast): with WT a warp is 8 column groups × the 4 row groups (`place`), so a
// k step's weight load is 8 distinct vec4s (one wavefront) and an activation load 4 rows (one
// wavefront, the padded rows in distinct banks) — two per k and warp; without WT a warp is 32
// column groups of one row group: 4 for the weights and 1 broadcast, five per k.
// Staging is software-pipelined: each thread loads its share of tile t + 1 from global memory
// into registers before it multiplies tile t, so the load latency hides behind the arithmetic; a
// tile wholly inside a hidden layer (the common case) is fetched without per-element bounds
// arithmetic. The weight tile's rows are padded by one vec4 (WS4) to spread the transposing
// stores over the banks.
// On layer 0 the input tile is staged into the first BK columns of the activation tile hs (which
// holds nothing yet). A last layer of at most THIN outputs (a value head, a policy head) uses one
// invocation per (row, output) instead.
// With SAMPLE (1 or 2), that many tape jobs' sets are policies whose thin heads are also sampled
// in the same workgroups, ã ~ π(·|head) for each of their rows, exactly as policy.wgsl's
// sample_into (`sample_rows`; src/backend/wgpu/mlp.rs): a forward and the policy samples of a
// gradient step in one dispatch.

// #if SAMPLE
// #include "tanh_gaussian.wgsl"
// #endif

const NT: u32 = 256u;
const R: u32 = 16u;      // @spec rows per workgroup (a multiple of 4)
const HMAX: u32 = 256u;  // @spec widest hidden layer (a multiple of 64)
const BK: u32 = 8u;      // @spec k depth of a staged weight tile (8, 16 or 32)
const THIN: u32 = 32u;   // @spec last layers up to this width: one invocation per output
const NP: u32 = 8u;      // @spec parameter bindings in use (1: every set reads p0, no switch per load)
const NO: u32 = 16u;     // @spec output bindings in use (8: only o0..o7 are stored to; or 16)
const HV: u32 = 1u;      // @spec 1: the activation tile is read four k at a time (one vec4 per row)
const HPAD: u32 = 4u;    // @spec padding of the activation tile's rows (0 or 4 floats)
const WT: u32 = 1u;      // @spec 1: a warp is 8 column groups × 4 row groups (else 32 × 1)
const WV: u32 = 1u;      // @spec 1: a thread stages four adjacent outputs' weights, one vec4 store
const HSK: u32 = 1u;     // @spec 1: the thin head's staged outputs k + 1 floats apart where they fit (else k)
const SW: u32 = 1u;      // @spec 1: one branch on the binding per hidden tile (`share`) and per four head weights staged
const SAMPLE: u32 = 0u;  // @spec 1 or 2: that many jobs' thin heads are sampled too (`smp`, `sample_rows`)
const TC: u32 = HMAX / 64u; // 1, 2 or 4
const TR: u32 = R / 4u;
const WS4: u32 = HMAX / 4u + 1u; // padded row stride of the staged weight tile, in vec4s
const HS: u32 = HMAX + HPAD; // row stride of the activation tile (a multiple of 4)
const NPF: u32 = HMAX * BK / NT; // weights each thread stages per tile (≤ 32: 8 vec4)
const NPX: u32 = (R * BK + NT - 1u) / NT; // input elements each thread stages per tile (≤ 4)

// One network of the dispatch.
struct Job {
    a: vec4<u32>, // x: input binding (0..2), y: mode, z: first output binding, w: first set
    b: vec4<u32>, // x: input width, y: last-layer width, z: mode 0's element offset, w: unused
}

struct MlpParams {
    rows: u32,
    n_layers: u32,
    n_sets: u32,
    n_jobs: u32,
    sizes: array<vec4<u32>, 2>, // hidden widths: sizes[l] for 0 < l < n_layers (the ends are per job)
    jobs: array<Job, 4>,
    set_info: array<vec4<u32>, 3>, // a byte per set (4 per word): bits 0-2 its binding, 3-4 its job
    offs: array<vec4<u32>, 10>, // element offset of each set's parameters (≤ 40 sets)
// #if SAMPLE
    // per sample, three vec4s from smp[3i]: the sampled set; its first output binding of ε, a,
    // log π, concat(s, a) (four in a row); A; the concat's stride and offset; seed (2 words),
    // stream (2), step, the noise's first element
    smp: array<vec4<u32>, 6>,
// #endif
}

@group(0) @binding(0) var<uniform> u: MlpParams;
@group(0) @binding(1) var<storage, read> x0: array<f32>;
@group(0) @binding(2) var<storage, read> x1: array<f32>;
@group(0) @binding(3) var<storage, read> x2: array<f32>;
@group(0) @binding(4) var<storage, read> p0: array<f32>;
@group(0) @binding(5) var<storage, read> p1: array<f32>;
@group(0) @binding(6) var<storage, read> p2: array<f32>;
@group(0) @binding(7) var<storage, read> p3: array<f32>;
@group(0) @binding(8) var<storage, read> p4: array<f32>;
@group(0) @binding(9) var<storage, read> p5: array<f32>;
@group(0) @binding(10) var<storage, read> p6: array<f32>;
@group(0) @binding(11) var<storage, read> p7: array<f32>;
@group(0) @binding(12) var<storage, read_write> o0: array<f32>;
@group(0) @binding(13) var<storage, read_write> o1: array<f32>;
@group(0) @binding(14) var<storage, read_write> o2: array<f32>;
@group(0) @binding(15) var<storage, read_write> o3: array<f32>;
@group(0) @binding(16) var<storage, read_write> o4: array<f32>;
@group(0) @binding(17) var<storage, read_write> o5: array<f32>;
@group(0) @binding(18) var<storage, read_write> o6: array<f32>;
@group(0) @binding(19) var<storage, read_write> o7: array<f32>;
@group(0) @binding(20) var<storage, read_write> o8: array<f32>;
@group(0) @binding(21) var<storage, read_write> o9: array<f32>;
@group(0) @binding(22) var<storage, read_write> o10: array<f32>;
@group(0) @binding(23) var<storage, read_write> o11: array<f32>;
@group(0) @binding(24) var<storage, read_write> o12: array<f32>;
@group(0) @binding(25) var<storage, read_write> o13: array<f32>;
@group(0) @binding(26) var<storage, read_write> o14: array<f32>;
@group(0) @binding(27) var<storage, read_write> o15: array<f32>;

// The current layer's input activations [row][col], element i at hs_ld(i) / hs_st(i, v). With HV
// the tile is an array of vec4s, so that the multiply loop reads a row's next four k in ONE load:
// every lane of a warp reads the same address (a broadcast), and a broadcast costs a shared-memory
// cycle however wide it is, so four scalar broadcasts per row and k-quad become one. Rows are
// HS = HMAX + HPAD floats apart: padded, the thin head's invocations (one per row, each reading
// its own row) hit different banks instead of all the same one.
// #if HV
var<workgroup> hs4: array<vec4<f32>, R * HS / 4u>;
fn hs_ld(i: u32) -> f32 { return hs4[i / 4u][i % 4u]; }
fn hs_st(i: u32, v: f32) { hs4[i / 4u][i % 4u] = v; }
fn hs_quad(i: u32) -> vec4<f32> { return hs4[i / 4u]; } // elements i..i+3, i a multiple of 4
// #else
var<workgroup> hs: array<f32, R * HS>;
fn hs_ld(i: u32) -> f32 { return hs[i]; }
fn hs_st(i: u32, v: f32) { hs[i] = v; }
fn hs_quad(i: u32) -> vec4<f32> { return vec4<f32>(hs[i], hs[i + 1u], hs[i + 2u], hs[i + 3u]); }
// #endif
var<workgroup> ws: array<vec4<f32>, BK * WS4>; // a weight tile [kk][out], out o in ws[kk·WS4 + o/4][o%4]

// The register tile: row rg + 4i in a_i, lane j = column TC·cg + j. Named vec4s, never an indexed
// array (a driver that does not unroll keeps indexed arrays in local memory; see dense.wgsl).
struct Acc {
    a0: vec4<f32>, a1: vec4<f32>, a2: vec4<f32>, a3: vec4<f32>,
    a4: vec4<f32>, a5: vec4<f32>, a6: vec4<f32>, a7: vec4<f32>,
}

// A thread's staged share of one tile: weight i (i < NPF) in component i % 4 of w_{i / 4}, input
// element i (i < NPX) in component i of xv.
struct Stage {
    w0: vec4<f32>, w1: vec4<f32>, w2: vec4<f32>, w3: vec4<f32>,
    w4: vec4<f32>, w5: vec4<f32>, w6: vec4<f32>, w7: vec4<f32>,
    xv: vec4<f32>,
}

fn info_of(s: u32) -> u32 {
    let w = s / 4u;
    return (u.set_info[w / 4u][w % 4u] >> (8u * (s % 4u))) & 0xffu;
}

fn sel_of(s: u32) -> u32 {
    return info_of(s) & 7u;
}

fn job_of(s: u32) -> Job {
    return u.jobs[info_of(s) >> 3u];
}

fn off_of(s: u32) -> u32 {
    return u.offs[s / 4u][s % 4u];
}

// Input width of layer l of job `jb`.
fn in_w(jb: Job, l: u32) -> u32 {
    if (l == 0u) {
        return jb.b.x;
    }
    return u.sizes[l / 4u][l % 4u];
}

// Output width of layer l of job `jb`.
fn out_w(jb: Job, l: u32) -> u32 {
    if (l + 1u == u.n_layers) {
        return jb.b.y;
    }
    let i = l + 1u;
    return u.sizes[i / 4u][i % 4u];
}

// Element i of input binding xb.
fn load_x(xb: u32, i: u32) -> f32 {
    switch xb {
        case 0u: { return x0[i]; }
        case 1u: { return x1[i]; }
        default: { return x2[i]; }
    }
}

fn load_p(sel: u32, i: u32) -> f32 {
    if (NP == 1u) {
        return p0[i];
    }
    switch sel {
        case 0u: { return p0[i]; }
        case 1u: { return p1[i]; }
        case 2u: { return p2[i]; }
        case 3u: { return p3[i]; }
        case 4u: { return p4[i]; }
        case 5u: { return p5[i]; }
        case 6u: { return p6[i]; }
        default: { return p7[i]; }
    }
}

fn store_o(j: u32, i: u32, v: f32) {
    if (NO > 8u && j >= 8u) { // (NO is a constant: the compiler drops what no dispatch uses)
        switch j {
            case 8u: { o8[i] = v; }
            case 9u: { o9[i] = v; }
            case 10u: { o10[i] = v; }
            case 11u: { o11[i] = v; }
            case 12u: { o12[i] = v; }
            case 13u: { o13[i] = v; }
            case 14u: { o14[i] = v; }
            default: { o15[i] = v; }
        }
        return;
    }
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

// Output (row, j) of layer l (width `width`) of set s of job `jb`, as its mode says.
fn emit(jb: Job, s: u32, l: u32, row: u32, j: u32, width: u32, v: f32) {
    let i = s - jb.a.w; // the set's place in its job
    if (jb.a.y == 0u) {
        if (l + 1u == u.n_layers) {
            store_o(jb.a.z, jb.b.z + (i * u.rows + row) * width + j, v);
        }
    } else {
        store_o(jb.a.z + i * u.n_layers + l, row * width + j, v);
    }
}

// Weight i of this thread's share of the tile at k0: W[o, k0 + kk] with o = e / BK, kk = e % BK,
// e = lid + NT·i (k-contiguous across lanes); its element index, or NONE outside the layer.
const NONE: u32 = 0xffffffffu;

fn w_idx(off: u32, kin: u32, nout: u32, k0: u32, lid: u32, i: u32) -> u32 {
    let e = lid + NT * i;
    let o = e / BK;
    let kk = e % BK;
    if (i < NPF && o < nout && k0 + kk < kin) {
        return off + o * kin + k0 + kk;
    }
    return NONE;
}

fn ld0(i: u32) -> f32 { if (i == NONE) { return 0.0; } return p0[i]; }
fn ld1(i: u32) -> f32 { if (i == NONE) { return 0.0; } return p1[i]; }
fn ld2(i: u32) -> f32 { if (i == NONE) { return 0.0; } return p2[i]; }
fn ld3(i: u32) -> f32 { if (i == NONE) { return 0.0; } return p3[i]; }
fn ld4_(i: u32) -> f32 { if (i == NONE) { return 0.0; } return p4[i]; }
fn ld5(i: u32) -> f32 { if (i == NONE) { return 0.0; } return p5[i]; }
fn ld6(i: u32) -> f32 { if (i == NONE) { return 0.0; } return p6[i]; }
fn ld7(i: u32) -> f32 { if (i == NONE) { return 0.0; } return p7[i]; }

// Four weights of binding `sel`: one branch on the binding per four loads (straight-line loads
// inside), none at all when the dispatch binds one parameter buffer (NP = 1).
fn ld4(sel: u32, i: vec4<u32>) -> vec4<f32> {
    if (NP == 1u || sel == 0u) {
        return vec4<f32>(ld0(i.x), ld0(i.y), ld0(i.z), ld0(i.w));
    }
    if (NP > 4u && sel >= 4u) { // (NP is a constant: the compiler drops what no dispatch uses)
        switch sel {
            case 4u: { return vec4<f32>(ld4_(i.x), ld4_(i.y), ld4_(i.z), ld4_(i.w)); }
            case 5u: { return vec4<f32>(ld5(i.x), ld5(i.y), ld5(i.z), ld5(i.w)); }
            case 6u: { return vec4<f32>(ld6(i.x), ld6(i.y), ld6(i.z), ld6(i.w)); }
            default: { return vec4<f32>(ld7(i.x), ld7(i.y), ld7(i.z), ld7(i.w)); }
        }
    }
    switch sel {
        case 1u: { return vec4<f32>(ld1(i.x), ld1(i.y), ld1(i.z), ld1(i.w)); }
        case 2u: { return vec4<f32>(ld2(i.x), ld2(i.y), ld2(i.z), ld2(i.w)); }
        default: { return vec4<f32>(ld3(i.x), ld3(i.y), ld3(i.z), ld3(i.w)); }
    }
}

// With WV the share's vec4 q is instead W[4·og + c, k0 + kk] (c < 4) with e = lid + NT·q,
// og = e / BK, kk = e % BK: four adjacent outputs at one k, which `put` stores as one vec4 (the
// transposing scalar stores of the other layout meet two to a bank at BK = 16 and 32).
fn w_idx4(off: u32, kin: u32, nout: u32, k0: u32, lid: u32, q: u32, c: u32) -> u32 {
    let e = lid + NT * q;
    let o = 4u * (e / BK) + c;
    let kk = e % BK;
    if (e < HMAX * BK / 4u && o < nout && k0 + kk < kin) {
        return off + o * kin + k0 + kk;
    }
    return NONE;
}

fn w4_at(sel: u32, off: u32, kin: u32, nout: u32, k0: u32, lid: u32, q: u32) -> vec4<f32> {
    if (WV == 1u) {
        return ld4(sel, vec4<u32>(w_idx4(off, kin, nout, k0, lid, q, 0u), w_idx4(off, kin, nout, k0, lid, q, 1u),
                                  w_idx4(off, kin, nout, k0, lid, q, 2u), w_idx4(off, kin, nout, k0, lid, q, 3u)));
    }
    let i = vec4<u32>(w_idx(off, kin, nout, k0, lid, 4u * q), w_idx(off, kin, nout, k0, lid, 4u * q + 1u),
                      w_idx(off, kin, nout, k0, lid, 4u * q + 2u), w_idx(off, kin, nout, k0, lid, 4u * q + 3u));
    return ld4(sel, i);
}

// Input element i of this thread's share of the layer-0 tile at k0: x[r0 + r, k0 + kk] with
// r = e / BK, kk = e % BK, e = lid + NT·i; 0 outside.
fn x_at(xb: u32, r0: u32, kin: u32, k0: u32, lid: u32, i: u32) -> f32 {
    let e = lid + NT * i;
    let r = e / BK;
    let kk = e % BK;
    if (i < NPX && r < R && r0 + r < u.rows && k0 + kk < kin) {
        return load_x(xb, (r0 + r) * kin + k0 + kk);
    }
    return 0.0;
}

// Load this thread's share of the tile at k0 from global memory (the input too on layer 0).
fn fetch(l: u32, xb: u32, sel: u32, off: u32, kin: u32, nout: u32, k0: u32, r0: u32, lid: u32) -> Stage {
    var st: Stage;
    st.w0 = w4_at(sel, off, kin, nout, k0, lid, 0u);
    if (NPF > 4u) { st.w1 = w4_at(sel, off, kin, nout, k0, lid, 1u); }
    if (NPF > 8u) { st.w2 = w4_at(sel, off, kin, nout, k0, lid, 2u); }
    if (NPF > 12u) { st.w3 = w4_at(sel, off, kin, nout, k0, lid, 3u); }
    if (NPF > 16u) { st.w4 = w4_at(sel, off, kin, nout, k0, lid, 4u); }
    if (NPF > 20u) { st.w5 = w4_at(sel, off, kin, nout, k0, lid, 5u); }
    if (NPF > 24u) { st.w6 = w4_at(sel, off, kin, nout, k0, lid, 6u); }
    if (NPF > 28u) { st.w7 = w4_at(sel, off, kin, nout, k0, lid, 7u); }
    if (l == 0u) {
        st.xv = vec4<f32>(x_at(xb, r0, kin, k0, lid, 0u), x_at(xb, r0, kin, k0, lid, 1u),
                          x_at(xb, r0, kin, k0, lid, 2u), x_at(xb, r0, kin, k0, lid, 3u));
    }
    return st;
}

// Element i of the share is W[o, k0 + kk] with e = lid + NT·i, o = e / BK = lid / BK + (NT/BK)·i
// and kk = e % BK = lid % BK (NT is a multiple of 4·BK): its place in ws is a fixed vec4 component
// of the thread plus (NT / 4BK)·i vec4s.
// (With WV, vec4 q is outputs 4·(lid/BK + (NT/BK)·q) + c: i0 = base + 4·(NT/BK)·kin·q, c·kin apart.)
fn w4_fast(sel: u32, base: u32, step: u32, q: u32, kin: u32) -> vec4<f32> {
    let i0 = base + step * (4u * q);
    let d = select(step, kin, WV == 1u); // between the vec4's components
    return ld4(sel, vec4<u32>(i0, i0 + d, i0 + 2u * d, i0 + 3u * d));
}

// `fetch` of a tile wholly inside a hidden layer (nout = HMAX, k0 + BK ≤ kin): the same values,
// weight i at base + i·(NT/BK)·kin with base = off + (lid/BK)·kin + lid%BK + k0 (with WV, the
// first output of the thread's vec4 q is 4·(lid/BK) + 4·(NT/BK)·q).
fn fetch_fast(sel: u32, off: u32, kin: u32, k0: u32, lid: u32) -> Stage {
    var st: Stage;
    let base = off + select(1u, 4u, WV == 1u) * (lid / BK) * kin + lid % BK + k0;
    let step = (NT / BK) * kin;
    if (SW == 1u && NP > 1u) {
        return share(sel, base, step, select(step, kin, WV == 1u));
    }
    st.w0 = w4_fast(sel, base, step, 0u, kin);
    if (NPF > 4u) { st.w1 = w4_fast(sel, base, step, 1u, kin); }
    if (NPF > 8u) { st.w2 = w4_fast(sel, base, step, 2u, kin); }
    if (NPF > 12u) { st.w3 = w4_fast(sel, base, step, 3u, kin); }
    if (NPF > 16u) { st.w4 = w4_fast(sel, base, step, 4u, kin); }
    if (NPF > 20u) { st.w5 = w4_fast(sel, base, step, 5u, kin); }
    if (NPF > 24u) { st.w6 = w4_fast(sel, base, step, 6u, kin); }
    if (NPF > 28u) { st.w7 = w4_fast(sel, base, step, 7u, kin); }
    return st;
}

// `fetch_fast`'s share with one branch on the binding for the whole tile (SW): a branch per
// four loads, as `ld4` has, ends each four's loads before the next can start (their values must
// be in the branch's result registers), so a tile's 32 loads went four at a time; here all of a
// binding's are straight-line code. Vec4 q's components are at i0 + 4·step·q + c·d (c < 4);
// every index is inside the layer (the fast path's tile is), so no NONE check.
fn share(sel: u32, base: u32, step: u32, d: u32) -> Stage {
    let i = vec4<u32>(base, base + d, base + 2u * d, base + 3u * d);
    let q = vec4<u32>(4u * step);
    if (NP > 4u && sel >= 4u) {
        switch sel {
            case 4u: { return share4(i, q); }
            case 5u: { return share5(i, q); }
            case 6u: { return share6(i, q); }
            default: { return share7(i, q); }
        }
    }
    switch sel {
        case 0u: { return share0(i, q); }
        case 1u: { return share1(i, q); }
        case 2u: { return share2(i, q); }
        default: { return share3(i, q); }
    }
}

// The share of binding pN at indices i + q·n (n < NPF / 4): one function per binding, since WGSL
// passes no storage pointers.
fn share0(i: vec4<u32>, q: vec4<u32>) -> Stage {
    var st: Stage;
    st.w0 = vec4<f32>(p0[i.x], p0[i.y], p0[i.z], p0[i.w]);
    if (NPF > 4u) { let j = i + q; st.w1 = vec4<f32>(p0[j.x], p0[j.y], p0[j.z], p0[j.w]); }
    if (NPF > 8u) { let j = i + 2u * q; st.w2 = vec4<f32>(p0[j.x], p0[j.y], p0[j.z], p0[j.w]); }
    if (NPF > 12u) { let j = i + 3u * q; st.w3 = vec4<f32>(p0[j.x], p0[j.y], p0[j.z], p0[j.w]); }
    if (NPF > 16u) { let j = i + 4u * q; st.w4 = vec4<f32>(p0[j.x], p0[j.y], p0[j.z], p0[j.w]); }
    if (NPF > 20u) { let j = i + 5u * q; st.w5 = vec4<f32>(p0[j.x], p0[j.y], p0[j.z], p0[j.w]); }
    if (NPF > 24u) { let j = i + 6u * q; st.w6 = vec4<f32>(p0[j.x], p0[j.y], p0[j.z], p0[j.w]); }
    if (NPF > 28u) { let j = i + 7u * q; st.w7 = vec4<f32>(p0[j.x], p0[j.y], p0[j.z], p0[j.w]); }
    return st;
}
fn share1(i: vec4<u32>, q: vec4<u32>) -> Stage {
    var st: Stage;
    st.w0 = vec4<f32>(p1[i.x], p1[i.y], p1[i.z], p1[i.w]);
    if (NPF > 4u) { let j = i + q; st.w1 = vec4<f32>(p1[j.x], p1[j.y], p1[j.z], p1[j.w]); }
    if (NPF > 8u) { let j = i + 2u * q; st.w2 = vec4<f32>(p1[j.x], p1[j.y], p1[j.z], p1[j.w]); }
    if (NPF > 12u) { let j = i + 3u * q; st.w3 = vec4<f32>(p1[j.x], p1[j.y], p1[j.z], p1[j.w]); }
    if (NPF > 16u) { let j = i + 4u * q; st.w4 = vec4<f32>(p1[j.x], p1[j.y], p1[j.z], p1[j.w]); }
    if (NPF > 20u) { let j = i + 5u * q; st.w5 = vec4<f32>(p1[j.x], p1[j.y], p1[j.z], p1[j.w]); }
    if (NPF > 24u) { let j = i + 6u * q; st.w6 = vec4<f32>(p1[j.x], p1[j.y], p1[j.z], p1[j.w]); }
    if (NPF > 28u) { let j = i + 7u * q; st.w7 = vec4<f32>(p1[j.x], p1[j.y], p1[j.z], p1[j.w]); }
    return st;
}

fn share2(i: vec4<u32>, q: vec4<u32>) -> Stage {
    var st: Stage;
    st.w0 = vec4<f32>(p2[i.x], p2[i.y], p2[i.z], p2[i.w]);
    if (NPF > 4u) { let j = i + q; st.w1 = vec4<f32>(p2[j.x], p2[j.y], p2[j.z], p2[j.w]); }
    if (NPF > 8u) { let j = i + 2u * q; st.w2 = vec4<f32>(p2[j.x], p2[j.y], p2[j.z], p2[j.w]); }
    if (NPF > 12u) { let j = i + 3u * q; st.w3 = vec4<f32>(p2[j.x], p2[j.y], p2[j.z], p2[j.w]); }
    if (NPF > 16u) { let j = i + 4u * q; st.w4 = vec4<f32>(p2[j.x], p2[j.y], p2[j.z], p2[j.w]); }
    if (NPF > 20u) { let j = i + 5u * q; st.w5 = vec4<f32>(p2[j.x], p2[j.y], p2[j.z], p2[j.w]); }
    if (NPF > 24u) { let j = i + 6u * q; st.w6 = vec4<f32>(p2[j.x], p2[j.y], p2[j.z], p2[j.w]); }
    if (NPF > 28u) { let j = i + 7u * q; st.w7 = vec4<f32>(p2[j.x], p2[j.y], p2[j.z], p2[j.w]); }
    return st;
}

fn share3(i: vec4<u32>, q: vec4<u32>) -> Stage {
    var st: Stage;
    st.w0 = vec4<f32>(p3[i.x], p3[i.y], p3[i.z], p3[i.w]);
    if (NPF > 4u) { let j = i + q; st.w1 = vec4<f32>(p3[j.x], p3[j.y], p3[j.z], p3[j.w]); }
    if (NPF > 8u) { let j = i + 2u * q; st.w2 = vec4<f32>(p3[j.x], p3[j.y], p3[j.z], p3[j.w]); }
    if (NPF > 12u) { let j = i + 3u * q; st.w3 = vec4<f32>(p3[j.x], p3[j.y], p3[j.z], p3[j.w]); }
    if (NPF > 16u) { let j = i + 4u * q; st.w4 = vec4<f32>(p3[j.x], p3[j.y], p3[j.z], p3[j.w]); }
    if (NPF > 20u) { let j = i + 5u * q; st.w5 = vec4<f32>(p3[j.x], p3[j.y], p3[j.z], p3[j.w]); }
    if (NPF > 24u) { let j = i + 6u * q; st.w6 = vec4<f32>(p3[j.x], p3[j.y], p3[j.z], p3[j.w]); }
    if (NPF > 28u) { let j = i + 7u * q; st.w7 = vec4<f32>(p3[j.x], p3[j.y], p3[j.z], p3[j.w]); }
    return st;
}

fn share4(i: vec4<u32>, q: vec4<u32>) -> Stage {
    var st: Stage;
    st.w0 = vec4<f32>(p4[i.x], p4[i.y], p4[i.z], p4[i.w]);
    if (NPF > 4u) { let j = i + q; st.w1 = vec4<f32>(p4[j.x], p4[j.y], p4[j.z], p4[j.w]); }
    if (NPF > 8u) { let j = i + 2u * q; st.w2 = vec4<f32>(p4[j.x], p4[j.y], p4[j.z], p4[j.w]); }
    if (NPF > 12u) { let j = i + 3u * q; st.w3 = vec4<f32>(p4[j.x], p4[j.y], p4[j.z], p4[j.w]); }
    if (NPF > 16u) { let j = i + 4u * q; st.w4 = vec4<f32>(p4[j.x], p4[j.y], p4[j.z], p4[j.w]); }
    if (NPF > 20u) { let j = i + 5u * q; st.w5 = vec4<f32>(p4[j.x], p4[j.y], p4[j.z], p4[j.w]); }
    if (NPF > 24u) { let j = i + 6u * q; st.w6 = vec4<f32>(p4[j.x], p4[j.y], p4[j.z], p4[j.w]); }
    if (NPF > 28u) { let j = i + 7u * q; st.w7 = vec4<f32>(p4[j.x], p4[j.y], p4[j.z], p4[j.w]); }
    return st;
}

fn share5(i: vec4<u32>, q: vec4<u32>) -> Stage {
    var st: Stage;
    st.w0 = vec4<f32>(p5[i.x], p5[i.y], p5[i.z], p5[i.w]);
    if (NPF > 4u) { let j = i + q; st.w1 = vec4<f32>(p5[j.x], p5[j.y], p5[j.z], p5[j.w]); }
    if (NPF > 8u) { let j = i + 2u * q; st.w2 = vec4<f32>(p5[j.x], p5[j.y], p5[j.z], p5[j.w]); }
    if (NPF > 12u) { let j = i + 3u * q; st.w3 = vec4<f32>(p5[j.x], p5[j.y], p5[j.z], p5[j.w]); }
    if (NPF > 16u) { let j = i + 4u * q; st.w4 = vec4<f32>(p5[j.x], p5[j.y], p5[j.z], p5[j.w]); }
    if (NPF > 20u) { let j = i + 5u * q; st.w5 = vec4<f32>(p5[j.x], p5[j.y], p5[j.z], p5[j.w]); }
    if (NPF > 24u) { let j = i + 6u * q; st.w6 = vec4<f32>(p5[j.x], p5[j.y], p5[j.z], p5[j.w]); }
    if (NPF > 28u) { let j = i + 7u * q; st.w7 = vec4<f32>(p5[j.x], p5[j.y], p5[j.z], p5[j.w]); }
    return st;
}

fn share6(i: vec4<u32>, q: vec4<u32>) -> Stage {
    var st: Stage;
    st.w0 = vec4<f32>(p6[i.x], p6[i.y], p6[i.z], p6[i.w]);
    if (NPF > 4u) { let j = i + q; st.w1 = vec4<f32>(p6[j.x], p6[j.y], p6[j.z], p6[j.w]); }
    if (NPF > 8u) { let j = i + 2u * q; st.w2 = vec4<f32>(p6[j.x], p6[j.y], p6[j.z], p6[j.w]); }
    if (NPF > 12u) { let j = i + 3u * q; st.w3 = vec4<f32>(p6[j.x], p6[j.y], p6[j.z], p6[j.w]); }
    if (NPF > 16u) { let j = i + 4u * q; st.w4 = vec4<f32>(p6[j.x], p6[j.y], p6[j.z], p6[j.w]); }
    if (NPF > 20u) { let j = i + 5u * q; st.w5 = vec4<f32>(p6[j.x], p6[j.y], p6[j.z], p6[j.w]); }
    if (NPF > 24u) { let j = i + 6u * q; st.w6 = vec4<f32>(p6[j.x], p6[j.y], p6[j.z], p6[j.w]); }
    if (NPF > 28u) { let j = i + 7u * q; st.w7 = vec4<f32>(p6[j.x], p6[j.y], p6[j.z], p6[j.w]); }
    return st;
}

fn share7(i: vec4<u32>, q: vec4<u32>) -> Stage {
    var st: Stage;
    st.w0 = vec4<f32>(p7[i.x], p7[i.y], p7[i.z], p7[i.w]);
    if (NPF > 4u) { let j = i + q; st.w1 = vec4<f32>(p7[j.x], p7[j.y], p7[j.z], p7[j.w]); }
    if (NPF > 8u) { let j = i + 2u * q; st.w2 = vec4<f32>(p7[j.x], p7[j.y], p7[j.z], p7[j.w]); }
    if (NPF > 12u) { let j = i + 3u * q; st.w3 = vec4<f32>(p7[j.x], p7[j.y], p7[j.z], p7[j.w]); }
    if (NPF > 16u) { let j = i + 4u * q; st.w4 = vec4<f32>(p7[j.x], p7[j.y], p7[j.z], p7[j.w]); }
    if (NPF > 20u) { let j = i + 5u * q; st.w5 = vec4<f32>(p7[j.x], p7[j.y], p7[j.z], p7[j.w]); }
    if (NPF > 24u) { let j = i + 6u * q; st.w6 = vec4<f32>(p7[j.x], p7[j.y], p7[j.z], p7[j.w]); }
    if (NPF > 28u) { let j = i + 7u * q; st.w7 = vec4<f32>(p7[j.x], p7[j.y], p7[j.z], p7[j.w]); }
    return st;
}

fn fetch_tile(l: u32, xb: u32, sel: u32, off: u32, kin: u32, nout: u32, k0: u32, r0: u32, lid: u32) -> Stage {
    // (At NPF < 4 — HMAX 64, BK 8 — a vec4 of the share holds fewer than four weights of the
    // tile, and the fast path's unguarded loads would reach past the layer.)
    if (NPF >= 4u && l > 0u && nout == HMAX && k0 + BK <= kin) {
        return fetch_fast(sel, off, kin, k0, lid);
    }
    return fetch(l, xb, sel, off, kin, nout, k0, r0, lid);
}

fn put_w4(lid: u32, q: u32, v: vec4<f32>) {
    if (WV == 1u) {
        if (lid + NT * q < HMAX * BK / 4u) { // (all q < NPF / 4 but at NPF = 2)
            ws[(lid % BK) * WS4 + lid / BK + (NT / BK) * q] = v; // outputs 4·og.. of row kk
        }
        return;
    }
    let o0 = lid / BK;
    let base = (lid % BK) * WS4 + o0 / 4u;
    let comp = o0 % 4u;
    for (var c = 0u; c < 4u; c = c + 1u) {
        let i = 4u * q + c;
        if (i < NPF) {
            ws[base + (NT / (4u * BK)) * i][comp] = v[c];
        }
    }
}

// Store the staged share into workgroup memory: weights into ws, the layer-0 input into hs.
fn put(l: u32, lid: u32, st: Stage) {
    put_w4(lid, 0u, st.w0);
    if (NPF > 4u) { put_w4(lid, 1u, st.w1); }
    if (NPF > 8u) { put_w4(lid, 2u, st.w2); }
    if (NPF > 12u) { put_w4(lid, 3u, st.w3); }
    if (NPF > 16u) { put_w4(lid, 4u, st.w4); }
    if (NPF > 20u) { put_w4(lid, 5u, st.w5); }
    if (NPF > 24u) { put_w4(lid, 6u, st.w6); }
    if (NPF > 28u) { put_w4(lid, 7u, st.w7); }
    if (l == 0u) {
        for (var i = 0u; i < NPX; i = i + 1u) {
            let e = lid + NT * i;
            if (e / BK < R) {
                hs_st((e / BK) * HS + e % BK, st.xv[i]);
            }
        }
    }
}

// This thread's TC columns TC·cg + j of staged weight row kk, in lanes j.
fn wvec(kk: u32, cg: u32) -> vec4<f32> {
    if (TC == 4u) {
        return ws[kk * WS4 + cg];
    } else if (TC == 2u) {
        let q = ws[kk * WS4 + cg / 2u];
        return select(q.zwxy, q, cg % 2u == 0u);
    }
    return vec4<f32>(ws[kk * WS4 + cg / 4u][cg % 4u], 0.0, 0.0, 0.0);
}

// acc += one k step: input column kb + kk of the tile's rows times staged weight row kk.
fn mac(acc: ptr<function, Acc>, kk: u32, kb: u32, rg: u32, cg: u32) {
    let wv = wvec(kk, cg);
    let hb = rg * HS + kb + kk;
    (*acc).a0 = (*acc).a0 + hs_ld(hb) * wv;
    if (TR > 1u) { (*acc).a1 = (*acc).a1 + hs_ld(hb + 4u * HS) * wv; }
    if (TR > 2u) { (*acc).a2 = (*acc).a2 + hs_ld(hb + 8u * HS) * wv; }
    if (TR > 3u) { (*acc).a3 = (*acc).a3 + hs_ld(hb + 12u * HS) * wv; }
    if (TR > 4u) { (*acc).a4 = (*acc).a4 + hs_ld(hb + 16u * HS) * wv; }
    if (TR > 5u) { (*acc).a5 = (*acc).a5 + hs_ld(hb + 20u * HS) * wv; }
    if (TR > 6u) { (*acc).a6 = (*acc).a6 + hs_ld(hb + 24u * HS) * wv; }
    if (TR > 7u) { (*acc).a7 = (*acc).a7 + hs_ld(hb + 28u * HS) * wv; }
}

// #if HV
// One row's four k steps kk..kk+3 in k order: exactly four `mac` steps on that accumulator.
fn quad(a: vec4<f32>, h: vec4<f32>, w0: vec4<f32>, w1: vec4<f32>, w2: vec4<f32>, w3: vec4<f32>) -> vec4<f32> {
    var v = a + h.x * w0;
    v = v + h.y * w1;
    v = v + h.z * w2;
    return v + h.w * w3;
}

// acc += four k steps kk..kk+3 (kb + kk a multiple of 4): each row's four inputs in one load.
fn mac4(acc: ptr<function, Acc>, kk: u32, kb: u32, rg: u32, cg: u32) {
    let w0 = wvec(kk, cg);
    let w1 = wvec(kk + 1u, cg);
    let w2 = wvec(kk + 2u, cg);
    let w3 = wvec(kk + 3u, cg);
    let h = (rg * HS + kb + kk) / 4u; // row rg + 4i is at h + i·HS vec4s
    (*acc).a0 = quad((*acc).a0, hs4[h], w0, w1, w2, w3);
    if (TR > 1u) { (*acc).a1 = quad((*acc).a1, hs4[h + HS], w0, w1, w2, w3); }
    if (TR > 2u) { (*acc).a2 = quad((*acc).a2, hs4[h + 2u * HS], w0, w1, w2, w3); }
    if (TR > 3u) { (*acc).a3 = quad((*acc).a3, hs4[h + 3u * HS], w0, w1, w2, w3); }
    if (TR > 4u) { (*acc).a4 = quad((*acc).a4, hs4[h + 4u * HS], w0, w1, w2, w3); }
    if (TR > 5u) { (*acc).a5 = quad((*acc).a5, hs4[h + 5u * HS], w0, w1, w2, w3); }
    if (TR > 6u) { (*acc).a6 = quad((*acc).a6, hs4[h + 6u * HS], w0, w1, w2, w3); }
    if (TR > 7u) { (*acc).a7 = quad((*acc).a7, hs4[h + 7u * HS], w0, w1, w2, w3); }
}
// #else
fn mac4(acc: ptr<function, Acc>, kk: u32, kb: u32, rg: u32, cg: u32) {
    for (var j = 0u; j < 4u; j = j + 1u) {
        mac(acc, kk + j, kb, rg, cg);
    }
}
// #endif

// Row rg + 4i of a layer's output tile: bias, then ReLU on hidden layers, into hs (where the next
// layer reads it and `emit_tile` stores it).
// This thread's TC biases (columns TC·cg + j of the layer whose biases start at boff), loaded
// once for all its rows (0 past nout).
fn bias_of(sel: u32, cg: u32, nout: u32, boff: u32) -> vec4<f32> {
    var i = vec4<u32>(NONE);
    for (var j = 0u; j < TC; j = j + 1u) {
        if (TC * cg + j < nout) {
            i[j] = boff + TC * cg + j;
        }
    }
    return ld4(sel, i);
}

fn finish_row(rg: u32, cg: u32, i: u32, nout: u32, bias: vec4<f32>, last: bool, acc: vec4<f32>) {
    let r = rg + 4u * i;
    for (var j = 0u; j < TC; j = j + 1u) {
        let o = TC * cg + j;
        if (o < nout) {
            var v = acc[j] + bias[j];
            if (!last) {
                v = max(v, 0.0);
            }
            hs_st(r * HS + o, v);
        }
    }
}

// Store layer l's output tile (in hs, behind a barrier) as the job's mode says; consecutive
// invocations store consecutive columns.
fn emit_tile(jb: Job, s: u32, l: u32, r0: u32, nout: u32, lid: u32) {
    if (jb.a.y == 0u && l + 1u < u.n_layers) {
        return; // "sets" keeps only the last layer
    }
    for (var e = lid; e < R * nout; e = e + NT) {
        let r = e / nout;
        let o = e % nout;
        if (r0 + r < u.rows) {
            emit(jb, s, l, r0 + r, o, nout, hs_ld(r * HS + o));
        }
    }
}

// A thin last layer, one invocation per (row, output): a plain dot product in k order, eight
// loads issued before their eight (dependent) adds. Reads the activations in hs and W (row-major
// [j][k]) staged in ws when `staged`, from global memory otherwise.
// The staged head weights as a flat array (thin_dot).
fn wsf(i: u32) -> f32 {
    return ws[i / 4u][i % 4u];
}

fn thin_dot(l: u32, xb: u32, sel: u32, off: u32, kin: u32, sk: u32, r0: u32, r: u32, j: u32, staged: bool) -> f32 {
    var acc = 0.0;
    if (l == 0u) {
        for (var k = 0u; k < kin; k = k + 1u) {
            acc = acc + load_x(xb, (r0 + r) * kin + k) * load_p(sel, off + j * kin + k);
        }
        return acc;
    }
    let hb = r * HS;
    var k = 0u;
    if (staged) {
        let wb = j * sk; // output j's staged weights (row stride sk: see the thin head's staging)
        for (; k + 8u <= kin; k = k + 8u) {
            let ha = hs_quad(hb + k);
            let hc = hs_quad(hb + k + 4u);
            let h0 = ha.x; let h1 = ha.y; let h2 = ha.z; let h3 = ha.w;
            let h4 = hc.x; let h5 = hc.y; let h6 = hc.z; let h7 = hc.w;
            let w0 = wsf(wb + k); let w1 = wsf(wb + k + 1u); let w2 = wsf(wb + k + 2u); let w3 = wsf(wb + k + 3u);
            let w4 = wsf(wb + k + 4u); let w5 = wsf(wb + k + 5u); let w6 = wsf(wb + k + 6u); let w7 = wsf(wb + k + 7u);
            acc = acc + h0 * w0; acc = acc + h1 * w1; acc = acc + h2 * w2; acc = acc + h3 * w3;
            acc = acc + h4 * w4; acc = acc + h5 * w5; acc = acc + h6 * w6; acc = acc + h7 * w7;
        }
        for (; k < kin; k = k + 1u) {
            acc = acc + hs_ld(hb + k) * wsf(wb + k);
        }
    } else {
        let wb = j * kin;
        for (; k < kin; k = k + 1u) {
            acc = acc + hs_ld(hb + k) * load_p(sel, off + wb + k);
        }
    }
    return acc;
}

// #if SAMPLE
// After the sampled set's thin head (nout = 2A outputs per row, in registers `hv` as the head's
// loop spread them): the tile's head rows into hs, then one invocation per row draws ã exactly
// as policy.wgsl's sample_into does from the head it stored — ε_j is draw_normal's element
// elem + r·A + j — into the outputs smp[b].y.. (ε, a, log π; a also into concat(s, a)), b the
// sample's first vec4 in smp.
fn sample_rows(b: u32, hv: vec4<f32>, r0: u32, nout: u32, lid: u32) {
    workgroupBarrier(); // every read of hs by the head is done
    var q = 0u;
    for (var e = lid; e < R * nout; e = e + NT) {
        hs_st((e / nout) * HS + e % nout, hv[q]);
        q = q + 1u;
    }
    workgroupBarrier();
    let r = r0 + lid;
    if (lid >= R || r >= u.rows) {
        return;
    }
    let o = u.smp[b].y;
    let na = u.smp[b].z;
    let stride = u.smp[b].w;
    let at = u.smp[b + 1u].x;
    let seed = u.smp[b + 1u].yz;
    let stream = vec2<u32>(u.smp[b + 1u].w, u.smp[b + 2u].x);
    var lp = 0.0;
    for (var j = 0u; j < na; j = j + 1u) {
        let e = tg_noise(seed, stream, u.smp[b + 2u].y, u.smp[b + 2u].z + r * na + j);
        store_o(o, r * na + j, e);
        let d = tg_sample(hs_ld(lid * HS + j), hs_ld(lid * HS + na + j), e);
        store_o(o + 1u, r * na + j, d.a);
        store_o(o + 3u, r * stride + at + j, d.a);
        lp = lp + d.lp;
    }
    store_o(o + 2u, r, lp);
}
// #endif

// Thread lid's (column group, row group): with WT, lid = 32w + 8a + b is column group 8w + b of
// row group a; else column group lid % 64 of row group lid / 64.
fn place(lid: u32) -> vec2<u32> {
    if (WT == 1u) {
        return vec2<u32>(lid % 8u + 8u * (lid / 32u), (lid / 8u) % 4u);
    }
    return vec2<u32>(lid % 64u, lid / 64u);
}

@compute @workgroup_size(NT)
fn mlp_forward(@builtin(workgroup_id) wid: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let r0 = wid.x * R;
    let s = wid.y;
    let sel = sel_of(s);
    let jb = job_of(s);
    let xb = jb.a.x;
    let g = place(lid);
    let cg = g.x;
    let rg = g.y;
    let nl = u.n_layers;
    var off = off_of(s); // W_l of the current layer
    for (var l = 0u; l < nl; l = l + 1u) {
        let kin = in_w(jb, l);
        let nout = out_w(jb, l);
        let last = l + 1u == nl;
        let boff = off + nout * kin;
        if (last && nout <= THIN) {
            // Every read of ws by the previous layer is behind the barrier before its epilogue.
            // Staged, output j's weights start at j·sk; with HSK sk = kin + 1 where that fits, so
            // that a warp's invocations (consecutive j of a row) read different banks, not all
            // the same one for kin a multiple of 32 (`thin_dot`; the same products in the same
            // order either way).
            let cap = 4u * BK * WS4;
            let staged = l > 0u && nout * kin <= cap;
            let sk = select(kin, kin + 1u, HSK == 1u && nout * (kin + 1u) <= cap);
            if (staged && SW == 0u) {
                for (var e = lid; e < nout * kin; e = e + NT) {
                    let t = e + (sk - kin) * (e / kin);
                    ws[t / 4u][t % 4u] = load_p(sel, off + e);
                }
            } else if (staged) {
                // Four elements NT apart per branch on the binding (`ld4`), so that a thread's
                // loads are in flight four at a time, not one (SW).
                let n = nout * kin;
                for (var e = lid; e < n; e = e + 4u * NT) {
                    let ev = vec4<u32>(e, e + NT, e + 2u * NT, e + 3u * NT);
                    let w = ld4(sel, select(vec4<u32>(NONE), vec4<u32>(off) + ev, ev < vec4<u32>(n)));
                    for (var c = 0u; c < 4u; c = c + 1u) {
                        if (ev[c] < n) {
                            let t = ev[c] + (sk - kin) * (ev[c] / kin);
                            ws[t / 4u][t % 4u] = w[c];
                        }
                    }
                }
            }
            workgroupBarrier(); // the staged head and the previous layer's epilogue in hs
            var hv = vec4<f32>(0.0); // this invocation's head values, for `sample_rows` (R·nout ≤ 4·NT)
            var q = 0u;
            for (var e = lid; e < R * nout; e = e + NT) {
                let r = e / nout;
                let j = e % nout;
                if (r0 + r < u.rows) {
                    let v = thin_dot(l, xb, sel, off, kin, sk, r0, r, j, staged) + load_p(sel, boff + j);
                    emit(jb, s, l, r0 + r, j, nout, v);
                    hv[q] = v;
                }
                q = q + 1u;
            }
// #if SAMPLE
            if (s == u.smp[0].x) {
                sample_rows(0u, hv, r0, nout, lid);
            } else if (SAMPLE > 1u && s == u.smp[3].x) {
                sample_rows(3u, hv, r0, nout, lid);
            }
// #endif
        } else {
            var acc: Acc;
            acc.a0 = vec4<f32>(0.0); acc.a1 = vec4<f32>(0.0); acc.a2 = vec4<f32>(0.0); acc.a3 = vec4<f32>(0.0);
            acc.a4 = vec4<f32>(0.0); acc.a5 = vec4<f32>(0.0); acc.a6 = vec4<f32>(0.0); acc.a7 = vec4<f32>(0.0);
            var st = fetch_tile(l, xb, sel, off, kin, nout, 0u, r0, lid);
            for (var k0 = 0u; k0 < kin; k0 = k0 + BK) {
                workgroupBarrier(); // every read of the previous tile (and layer) is done
                put(l, lid, st);
                workgroupBarrier();
                if (k0 + BK < kin) {
                    st = fetch_tile(l, xb, sel, off, kin, nout, k0 + BK, r0, lid); // in flight during the FMAs
                }
                let kb = select(k0, 0u, l == 0u); // layer 0: the input tile sits in columns [0, BK)
                if (k0 + BK <= kin) {
                    for (var kk = 0u; kk < BK; kk = kk + 4u) {
                        mac4(&acc, kk, kb, rg, cg); // (BK and kb are multiples of 4)
                    }
                } else {
                    for (var kk = 0u; kk < kin - k0; kk = kk + 1u) {
                        mac(&acc, kk, kb, rg, cg);
                    }
                }
            }
            workgroupBarrier(); // every read of hs is done before the epilogue overwrites it
            // Epilogue: bias after the sum, ReLU on hidden layers; the outputs become the next
            // layer's input tile, and are stored from there.
            let bias = bias_of(sel, cg, nout, boff);
            finish_row(rg, cg, 0u, nout, bias, last, acc.a0);
            if (TR > 1u) { finish_row(rg, cg, 1u, nout, bias, last, acc.a1); }
            if (TR > 2u) { finish_row(rg, cg, 2u, nout, bias, last, acc.a2); }
            if (TR > 3u) { finish_row(rg, cg, 3u, nout, bias, last, acc.a3); }
            if (TR > 4u) { finish_row(rg, cg, 4u, nout, bias, last, acc.a4); }
            if (TR > 5u) { finish_row(rg, cg, 5u, nout, bias, last, acc.a5); }
            if (TR > 6u) { finish_row(rg, cg, 6u, nout, bias, last, acc.a6); }
            if (TR > 7u) { finish_row(rg, cg, 7u, nout, bias, last, acc.a7); }
            workgroupBarrier(); // the tile is complete in hs
            emit_tile(jb, s, l, r0, nout, lid);
        }
        off = boff + nout;
    }
}
