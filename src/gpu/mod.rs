//! GPU foundations for the wgpu backend: the device context, the WGSL shader sources and their
//! composition, the pipeline cache, and host-side wrappers that record the kernels.
//!
//! Recording model: each kernel wrapper (`DenseOp`, `RngFillOp`, …) is built once with its
//! buffers, parameters and bind group, then `encode`d into compute passes as often as needed, so
//! a gradient step is a pre-built sequence of dispatches with no host work or sync inside.

pub mod context;
pub mod dense;
pub mod pipelines;
pub mod rng_fill;
pub mod shaders;

pub use context::{AdapterSummary, GpuContext, GpuError, GpuOptions, ShaderChecks, adapters};

/// Split `groups` workgroups into a dispatch grid within the per-dimension limit
/// (kernels index linearly as `wid.x + wid.y·nwg.x` and bound-check the tail).
pub fn grid_1d(groups: u32, max_per_dim: u32) -> (u32, u32, u32) {
    if groups <= max_per_dim {
        (groups.max(1), 1, 1)
    } else {
        let x = max_per_dim;
        (x, groups.div_ceil(x), 1)
    }
}
