// The minibatch of a gradient step: the indices of draw_indices (rng_fill.wgsl) computed inline,
// and every row gather of the step (copy.wgsl's gather_rows) at once. A library with bindings of
// its own, from the `// @spec` base GB on, so that it runs alone (gather.wgsl, GB = 1) or in the
// workgroups after another kernel's (adam.wgsl `GATHER`: the next step's minibatch beside this
// step's Adam, src/backend/wgpu/held.rs).
//
// Row r's replay index is i_r = below(bound, block(seed, stream, (r >> 2, step))[r & 3]) —
// exactly draw_indices — and is also stored to idx[r]. Part q copies src_q[i_r·cols_q + c] to
// dst_q[r·stride_q + off_q + c] for c < cols_q; parts are laid end to end over the linear
// invocation index (part q owns rows·cols_q invocations). Sources are bindings s0..s5, outputs
// d0..d7 (chosen per part), so one replay field may feed several outputs and several parts may
// fill disjoint columns of one output. The includer passes the parameters from its uniform block.

// #include "rng.wgsl"

const GB: u32 = 1u;   // @spec binding of idx; the sources follow it, then the outputs
const G_S5: u32 = 1u; // @spec 0: no binding for the sixth source (a joined dispatch binds only what it uses)
const G_D6: u32 = 1u; // @spec 0: no binding for the seventh output
const G_D7: u32 = 1u; // @spec 0: no binding for the eighth output

struct GatherParams {
    seed: vec2<u32>,
    stream: vec2<u32>,
    step: u32,
    bound: u32,
    rows: u32,
    nparts: u32,
    // part q: word 2q = cols | stride << 16, word 2q + 1 = off | src << 16 | dst << 20
    parts: array<vec4<u32>, 4>,
}

@group(0) @binding(GB) var<storage, read_write> idx: array<u32>;
@group(0) @binding(GB + 1u) var<storage, read> s0: array<f32>;
@group(0) @binding(GB + 2u) var<storage, read> s1: array<f32>;
@group(0) @binding(GB + 3u) var<storage, read> s2: array<f32>;
@group(0) @binding(GB + 4u) var<storage, read> s3: array<f32>;
@group(0) @binding(GB + 5u) var<storage, read> s4: array<f32>;
// #if G_S5
@group(0) @binding(GB + 6u) var<storage, read> s5: array<f32>;
// #endif
@group(0) @binding(GB + 7u) var<storage, read_write> d0: array<f32>;
@group(0) @binding(GB + 8u) var<storage, read_write> d1: array<f32>;
@group(0) @binding(GB + 9u) var<storage, read_write> d2: array<f32>;
@group(0) @binding(GB + 10u) var<storage, read_write> d3: array<f32>;
@group(0) @binding(GB + 11u) var<storage, read_write> d4: array<f32>;
@group(0) @binding(GB + 12u) var<storage, read_write> d5: array<f32>;
// #if G_D6
@group(0) @binding(GB + 13u) var<storage, read_write> d6: array<f32>;
// #endif
// #if G_D7
@group(0) @binding(GB + 14u) var<storage, read_write> d7: array<f32>;
// #endif

fn read_src(j: u32, i: u32) -> f32 {
    switch j {
        case 0u: { return s0[i]; }
        case 1u: { return s1[i]; }
        case 2u: { return s2[i]; }
        case 3u: { return s3[i]; }
// #if G_S5
        case 4u: { return s4[i]; }
        default: { return s5[i]; }
// #else
        default: { return s4[i]; } // the host names no sixth source then
// #endif
    }
}

fn write_dst(j: u32, i: u32, v: f32) {
    switch j {
        case 0u: { d0[i] = v; }
        case 1u: { d1[i] = v; }
        case 2u: { d2[i] = v; }
        case 3u: { d3[i] = v; }
        case 4u: { d4[i] = v; }
// #if G_D6
        case 6u: { d6[i] = v; }
// #endif
// #if G_D7
        case 7u: { d7[i] = v; }
// #endif
        default: { d5[i] = v; } // output 5 (the host names no output past the bound ones)
    }
}

// Word w of the parts table.
fn part_word(g: GatherParams, w: u32) -> u32 {
    return g.parts[w / 4u][w % 4u];
}

// Element e of the minibatch of parameters g (the linear invocation index over every part); past
// the last part, nothing.
fn minibatch_at(g: GatherParams, e: u32) {
    var start = 0u;
    var q = g.nparts;
    for (var k = 0u; k < g.nparts; k = k + 1u) {
        let cnt = g.rows * (part_word(g, 2u * k) & 0xFFFFu);
        if (q == g.nparts) {
            if (e < start + cnt) {
                q = k;
            } else {
                start = start + cnt;
            }
        }
    }
    if (q == g.nparts) {
        return;
    }
    let w0 = part_word(g, 2u * q);
    let w1 = part_word(g, 2u * q + 1u);
    let cols = w0 & 0xFFFFu;
    let stride = w0 >> 16u;
    let off = w1 & 0xFFFFu;
    let src = (w1 >> 16u) & 0xFu;
    let dst = w1 >> 20u;
    let local = e - start;
    let r = local / cols;
    let c = local % cols;
    let blk = rng_block(g.seed, g.stream, vec2<u32>(r >> 2u, g.step));
    let i = rng_below(g.bound, blk[r & 3u]);
    if (q == 0u && c == 0u) {
        idx[r] = i;
    }
    write_dst(dst, r * stride + off + c, read_src(src, i * cols + c));
}
