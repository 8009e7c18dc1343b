// The minibatch of a gradient step in ONE dispatch: the indices of draw_indices (rng_fill.wgsl)
// computed inline, and every row gather of the step (copy.wgsl's gather_rows) at once.
//
// Row r's replay index is i_r = below(bound, block(seed, stream, (r >> 2, step))[r & 3]) —
// exactly draw_indices — and is also stored to idx[r]. Part q copies src_q[i_r·cols_q + c] to
// dst_q[r·stride_q + off_q + c] for c < cols_q; parts are laid end to end over the linear
// invocation index (part q owns rows·cols_q invocations). Sources are bindings s0..s5, outputs
// d0..d7 (chosen per part), so one replay field may feed several outputs and several parts may
// fill disjoint columns of one output.

// #include "rng.wgsl"

const WG: u32 = 256u; // @spec workgroup size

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

@group(0) @binding(0) var<uniform> u: GatherParams;
@group(0) @binding(1) var<storage, read_write> idx: array<u32>;
@group(0) @binding(2) var<storage, read> s0: array<f32>;
@group(0) @binding(3) var<storage, read> s1: array<f32>;
@group(0) @binding(4) var<storage, read> s2: array<f32>;
@group(0) @binding(5) var<storage, read> s3: array<f32>;
@group(0) @binding(6) var<storage, read> s4: array<f32>;
@group(0) @binding(7) var<storage, read> s5: array<f32>;
@group(0) @binding(8) var<storage, read_write> d0: array<f32>;
@group(0) @binding(9) var<storage, read_write> d1: array<f32>;
@group(0) @binding(10) var<storage, read_write> d2: array<f32>;
@group(0) @binding(11) var<storage, read_write> d3: array<f32>;
@group(0) @binding(12) var<storage, read_write> d4: array<f32>;
@group(0) @binding(13) var<storage, read_write> d5: array<f32>;
@group(0) @binding(14) var<storage, read_write> d6: array<f32>;
@group(0) @binding(15) var<storage, read_write> d7: array<f32>;

fn word(w: u32) -> u32 {
    return u.parts[w / 4u][w % 4u];
}

fn read_src(j: u32, i: u32) -> f32 {
    switch j {
        case 0u: { return s0[i]; }
        case 1u: { return s1[i]; }
        case 2u: { return s2[i]; }
        case 3u: { return s3[i]; }
        case 4u: { return s4[i]; }
        default: { return s5[i]; }
    }
}

fn write_dst(j: u32, i: u32, v: f32) {
    switch j {
        case 0u: { d0[i] = v; }
        case 1u: { d1[i] = v; }
        case 2u: { d2[i] = v; }
        case 3u: { d3[i] = v; }
        case 4u: { d4[i] = v; }
        case 5u: { d5[i] = v; }
        case 6u: { d6[i] = v; }
        default: { d7[i] = v; }
    }
}

@compute @workgroup_size(WG)
fn sample_gather(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) lid: u32) {
    let e = (wid.x + wid.y * nwg.x) * WG + lid;
    var start = 0u;
    var q = u.nparts;
    for (var k = 0u; k < u.nparts; k = k + 1u) {
        let cnt = u.rows * (word(2u * k) & 0xFFFFu);
        if (q == u.nparts) {
            if (e < start + cnt) {
                q = k;
            } else {
                start = start + cnt;
            }
        }
    }
    if (q == u.nparts) {
        return;
    }
    let w0 = word(2u * q);
    let w1 = word(2u * q + 1u);
    let cols = w0 & 0xFFFFu;
    let stride = w0 >> 16u;
    let off = w1 & 0xFFFFu;
    let src = (w1 >> 16u) & 0xFu;
    let dst = w1 >> 20u;
    let local = e - start;
    let r = local / cols;
    let c = local % cols;
    let blk = rng_block(u.seed, u.stream, vec2<u32>(r >> 2u, u.step));
    let i = rng_below(u.bound, blk[r & 3u]);
    if (q == 0u && c == 0u) {
        idx[r] = i;
    }
    write_dst(dst, r * stride + off + c, read_src(src, i * cols + c));
}
