// The minibatch of a gradient step in ONE dispatch (minibatch.wgsl, its bindings from 1): the
// indices of draw_indices computed inline and every row gather of the step at once.

// #include "minibatch.wgsl"

const WG: u32 = 256u; // @spec workgroup size

@group(0) @binding(0) var<uniform> u: GatherParams;

@compute @workgroup_size(WG)
fn sample_gather(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) lid: u32) {
    minibatch_at(u, (wid.x + wid.y * nwg.x) * WG + lid);
}
