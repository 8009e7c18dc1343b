//! The backend test suite (`asac_gpu::backend::testsuite`) instantiated for the CPU backend.

asac_gpu::backend_testsuite!(asac_gpu::backend::CpuBackend::new());
