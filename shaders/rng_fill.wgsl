// Fill a buffer with random words drawn from one Philox (seed, stream), starting at a counter.
//
// Output word k (k < n) comes from block `counter + k / 4`, word `k % 4`: exactly the k-th
// `next_u32()` of `rng::Philox` positioned at that counter. Invocation i handles words 4i..4i+3.
// Entry points (one per kind of draw; the output buffer is u32 words, floats stored as their bits):
//   fill_blocks   the raw words
//   fill_uniform  rng_uniform_f32(word)            (f32 bits)
//   fill_below    rng_below(p.below_n, word)       (an index in [0, below_n))
//   fill_normal   rng_normal_pair(w0, w1), rng_normal_pair(w2, w3) per block (f32 bits)
//
// And the backend's draws (src/backend/mod.rs, module `draws`; counter = (step << 32) | group),
// one invocation per element i < n, `counter` unused:
//   draw_indices  out[i] = below(below_n, block(seed, stream, (step, i >> 2))[i & 3])
//   draw_normal   g = elem_offset + i, w = block(seed, stream, (step, g >> 2)), pair q = (g >> 1) & 1:
//                 out[i] = normal_pair(w[2q], w[2q + 1]).{cos if g even, sin if g odd} (f32 bits)

// #include "rng.wgsl"

const WG: u32 = 64u; // @spec workgroup size

struct FillParams {
    seed: vec2<u32>,
    stream: vec2<u32>,
    counter: vec2<u32>,
    n: u32,       // number of words to write
    below_n: u32, // bound for fill_below
    out_offset: u32, // first word written in `out`
    step: u32,       // draw_*: the step (high counter word)
    elem_offset: u32, // draw_normal: global index of element 0
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: FillParams;
@group(0) @binding(1) var<storage, read_write> out: array<u32>;

// The linear invocation index over a (possibly 2-D) dispatch grid.
fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid;
}

fn draw(i: u32) -> vec4<u32> {
    return rng_block(p.seed, p.stream, rng_add64(p.counter, i));
}

fn store4(i: u32, v: vec4<u32>) {
    let k = 4u * i;
    if (k < p.n) { out[p.out_offset + k] = v.x; }
    if (k + 1u < p.n) { out[p.out_offset + k + 1u] = v.y; }
    if (k + 2u < p.n) { out[p.out_offset + k + 2u] = v.z; }
    if (k + 3u < p.n) { out[p.out_offset + k + 3u] = v.w; }
}

@compute @workgroup_size(WG)
fn fill_blocks(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (4u * i >= p.n) { return; }
    store4(i, draw(i));
}

@compute @workgroup_size(WG)
fn fill_uniform(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (4u * i >= p.n) { return; }
    let w = draw(i);
    store4(i, vec4<u32>(bitcast<u32>(rng_uniform_f32(w.x)), bitcast<u32>(rng_uniform_f32(w.y)),
                        bitcast<u32>(rng_uniform_f32(w.z)), bitcast<u32>(rng_uniform_f32(w.w))));
}

@compute @workgroup_size(WG)
fn fill_below(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (4u * i >= p.n) { return; }
    let w = draw(i);
    let n = p.below_n;
    store4(i, vec4<u32>(rng_below(n, w.x), rng_below(n, w.y), rng_below(n, w.z), rng_below(n, w.w)));
}

@compute @workgroup_size(WG)
fn fill_normal(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (4u * i >= p.n) { return; }
    let w = draw(i);
    let a = rng_normal_pair(w.x, w.y);
    let b = rng_normal_pair(w.z, w.w);
    store4(i, bitcast<vec4<u32>>(vec4<f32>(a, b)));
}

@compute @workgroup_size(WG)
fn draw_indices(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i >= p.n) { return; }
    let w = rng_block(p.seed, p.stream, vec2<u32>(i >> 2u, p.step));
    out[p.out_offset + i] = rng_below(p.below_n, w[i & 3u]);
}

@compute @workgroup_size(WG)
fn draw_normal(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i >= p.n) { return; }
    let g = p.elem_offset + i;
    let w = rng_block(p.seed, p.stream, vec2<u32>(g >> 2u, p.step));
    let q = (g >> 1u) & 1u;
    let z = rng_normal_pair(w[2u * q], w[2u * q + 1u]);
    out[p.out_offset + i] = bitcast<u32>(select(z.y, z.x, (g & 1u) == 0u));
}
