//! The learner test suite (`asac_gpu::learner::testsuite`) instantiated for the CPU backend.

asac_gpu::learner_testsuite!(asac_gpu::backend::CpuBackend::new());
