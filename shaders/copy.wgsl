// Data movement for the wgpu backend: whole-buffer copy, strided column-block copy, row gather.
// One invocation per element; 1-D or 2-D grids (index = (wid.x + wid.y·nwg.x)·WG + lid).

const WG: u32 = 256u; // @spec workgroup size

struct CopyParams {
    n: u32,          // copy: element count
    rows: u32,
    cols: u32,
    src_stride: u32,
    src_off: u32,
    dst_stride: u32,
    dst_off: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: CopyParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> idx: array<u32>;
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid;
}

// dst[i] = src[i], i < n.
@compute @workgroup_size(WG)
fn copy(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i < p.n) {
        dst[i] = src[i];
    }
}

// dst[r·dst_stride + dst_off + c] = src[r·src_stride + src_off + c], r < rows, c < cols.
@compute @workgroup_size(WG)
fn copy_cols(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let e = linear_id(wid, nwg, lid);
    if (e >= p.rows * p.cols) {
        return;
    }
    let r = e / p.cols;
    let c = e % p.cols;
    dst[r * p.dst_stride + p.dst_off + c] = src[r * p.src_stride + p.src_off + c];
}

// dst[r·dst_stride + dst_off + c] = src[idx[r]·cols + c], r < rows, c < cols.
@compute @workgroup_size(WG)
fn gather_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let e = linear_id(wid, nwg, lid);
    if (e >= p.rows * p.cols) {
        return;
    }
    let r = e / p.cols;
    let c = e % p.cols;
    dst[r * p.dst_stride + p.dst_off + c] = src[idx[r] * p.cols + c];
}
