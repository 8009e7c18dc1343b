// Grid-barrier probe (benches/coop_probe.rs; not part of the trainer): is a barrier across the
// whole grid, inside ONE dispatch, cheaper on the card than the boundary between two dependent
// dispatches? A gradient step is ≈ 14 dependent dispatches, and at the 32-wide floor each costs
// ≈ 5 µs on the H200 of session 11 whatever its arithmetic; WGSL has no grid-wide barrier, but
// a persistent kernel can build one from an atomic counter when every workgroup of the dispatch
// is resident at once (nothing in WGSL promises that; a spin limit turns a grid that is not
// resident into a reported failure instead of a hang).
//
// Work per phase, identical in both forms: invocation (g, i) of W workgroups of 256 sets
// dst[g·256 + i] = src[((g + 1) mod W)·256 + i] + 1 — every workgroup reads what another wrote
// in the phase before, at the same address every other phase, and a value counts the phases
// behind it, so a stale read (or a phase run out of turn) shows as a wrong result. Phase p reads va and writes vb when p is even, the reverse when odd.
//   `phases`: u.x phases in one dispatch, a grid barrier after each.
//   `chain`:  one phase per dispatch (u.x = 1); the probe alternates two bind groups (va, vb) and
//             (vb, va), and wgpu puts its barrier between the dispatches.
// The barrier: one word, generation << 16 | arrivals. Invocation 0 of each workgroup adds an
// arrival after a storage barrier (which orders the workgroup's writes at device scope); the
// last arrival starts the next generation and zeroes the count in one atomic add; the others
// spin until the generation changes, or count a timeout in bar[1] after u.y loads and stop.
// (lavapipe, which runs a dispatch's workgroups a few at a time, gives timeouts here.)
// The data buffers are `@coherent`: their loads must not be served from a cache that another
// workgroup's stores bypassed (the probe also runs a copy with the decoration stripped).

@group(0) @binding(0) var<uniform> u: vec4<u32>; // x: phases, y: spin limit
@group(0) @binding(1) var<storage, read_write> bar: array<atomic<u32>, 2>;
@group(0) @binding(2) @coherent var<storage, read_write> va: array<u32>;
@group(0) @binding(3) @coherent var<storage, read_write> vb: array<u32>;

var<workgroup> failed: u32;

fn phase(p: u32, g: u32, w: u32, i: u32) {
    let src = ((g + 1u) % w) * 256u + i;
    let dst = g * 256u + i;
    if ((p & 1u) == 0u) {
        vb[dst] = va[src] + 1u;
    } else {
        va[dst] = vb[src] + 1u;
    }
}

// Every workgroup of the grid past this point has finished the phase before; false if a
// timeout was counted anywhere (the results are then void).
fn grid_barrier(i: u32, w: u32) -> bool {
    storageBarrier();
    if (i == 0u) {
        let old = atomicAdd(&bar[0], 1u);
        let generation = old >> 16u;
        if ((old & 0xffffu) + 1u == w) {
            atomicAdd(&bar[0], 0x10000u - w);
        } else {
            var spins = 0u;
            var seen = generation;
            loop {
                seen = atomicLoad(&bar[0]) >> 16u;
                if (seen != generation || spins >= u.y) {
                    break;
                }
                spins += 1u;
            }
            // Judged by what was seen, not by the count: llvmpipe ends any loop after 65 535
            // iterations on its own.
            if (seen == generation) {
                atomicAdd(&bar[1], 1u);
            }
        }
        failed = atomicLoad(&bar[1]);
    }
    storageBarrier();
    return workgroupUniformLoad(&failed) == 0u;
}

@compute @workgroup_size(256)
fn phases(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) i: u32) {
    for (var p = 0u; p < u.x; p += 1u) {
        phase(p, wg.x, nwg.x, i);
        if (!grid_barrier(i, nwg.x)) {
            break;
        }
    }
}

@compute @workgroup_size(256)
fn chain(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) i: u32) {
    phase(0u, wg.x, nwg.x, i);
}
