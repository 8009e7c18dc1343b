//! The generic backend test suite (src/backend/testsuite.rs), unchanged, against the wgpu backend:
//! once with the default (fused / tiled / tree-reduction) kernels and once with the simple
//! reference kernels (naive dense, sequential reductions). Skips with "SKIP: no wgpu adapter"
//! when there is none.

use asac_gpu::backend::wgpu::{WgpuBackend, WgpuOptions};

mod default_kernels {
    use super::*;
    asac_gpu::backend_testsuite!(match WgpuBackend::for_tests(WgpuOptions::default()) {
        Some(b) => b,
        None => return,
    });
}

mod simple_kernels {
    use super::*;
    asac_gpu::backend_testsuite!(match WgpuBackend::for_tests(WgpuOptions::simple()) {
        Some(b) => b,
        None => return,
    });
}
