"""JAX configuration shared by the checks and their worker processes: CPU, float64, XLA's
backend optimisation level lowered (compile time dominates on 2 cores; float64 numerics are
unchanged up to rounding) and a persistent compilation cache (`$ASAC_JAX_CACHE`, default
`~/.cache/asac-gpu/jax`). `setup()` must run before jax is imported."""
import os


def set_env():
    """The environment JAX reads at import (inherited by worker processes)."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true")


def setup():
    set_env()
    import jax

    jax.config.update("jax_enable_x64", True)
    cache = os.environ.get("ASAC_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "asac-gpu", "jax"))
    os.makedirs(cache, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return jax
