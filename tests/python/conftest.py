"""Shared setup of the Python reference checks (run: `.deps/venv/bin/python -m pytest tests/python -q`,
or through `cargo test --locked`, whose tests/python_checks.rs runs exactly that).

JAX runs on the CPU in float64 (_jaxcfg.py). XLA's CPU compile time dominates the MJX checks on
a 2-core machine, so compiled programs are cached on disk (`$ASAC_JAX_CACHE`, default
`~/.cache/asac-gpu/jax`) and XLA's backend optimisation level is lowered (numerics are unchanged
in float64 up to rounding; the MJX tolerances in test_mjx_parity.py were measured with these flags).
"""
import os
import sys

import pytest

import _jaxcfg

_jaxcfg.set_env()  # before anything imports jax

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(ROOT, "tools"))  # the SB3 adapter lives in tools/

try:
    import asac_gpu  # noqa: F401
except ImportError as e:  # pragma: no cover - a setup problem, reported once, loudly
    raise pytest.UsageError(
        f"the asac_gpu module is not importable from {sys.executable} ({e}); "
        "run tools/setup.sh (it builds tools/pybridge with maturin into .deps/venv)"
    ) from e

TASKS = [
    "Hopper-v5",
    "Walker2d-v5",
    "HalfCheetah-v5",
    "Ant-v5",
    "Humanoid-v5",
    "InvertedDoublePendulum-v5",
    "InvertedPendulum-v5",
]


def jax_setup():
    """Import jax configured for the checks (see _jaxcfg.py)."""
    import _jaxcfg

    return _jaxcfg.setup()
