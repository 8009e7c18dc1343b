"""Running our `bench-update` and the jitted-JAX anchor (`../shared/anchors/gpu/jax_sac.py`) as
subprocesses and reading their throughput lines: the shared part of the side-by-side benchmarks
(`bench_cpu_vs_anchors.py`, `bench_gpu_vs_jax.py`). Each call returns {(K, batch): steps/s}."""
import os
import re
import subprocess
import sys

# `bench-update`: "... batch 256 hidden [256, 256] K=10: 3858.1 gradient steps/s (host ...)"
OURS_LINE = re.compile(r"batch (\d+) hidden \[[\d, ]+\] K=(\d+): ([\d.]+) gradient steps/s")
# jax_sac.py's bench(): "jax-scan  K=10 B=  256  updates/s=     6393  samples/s=..."
JAX_LINE = re.compile(r"K=\s*(\d+) B=\s*(\d+)\s+updates/s=\s*([\d.]+)")

# The anchor's bench(K, B, n) for each "KxBxN" argument, after its module body (everything before
# its `if __name__` block) run with obs_dim from the second argument.
JAX_SNIPPET = r"""
import sys
path, obs, cfgs = sys.argv[1], sys.argv[2], [tuple(map(int, c.split("x"))) for c in sys.argv[3:]]
sys.argv = ["jax_sac.py", obs]
src = open(path).read().split("if __name__")[0]
exec(src)
print("jax devices:", jax.devices(), flush=True)
for K, B, n in cfgs:
    bench(K, B, n=n, reps=3)
"""


def fail(what, proc):
    tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
    sys.exit(f"error: {what} exited with status {proc.returncode}; its last lines:\n{tail}")


def parse_ours(text):
    return {(int(k), int(b)): float(v) for b, k, v in OURS_LINE.findall(text)}


def parse_jax(text):
    return {(int(k), int(b)): float(v) for k, b, v in JAX_LINE.findall(text)}


def by_k(got):
    """{(K, batch): v} at one batch -> {K: v}."""
    return {k: v for (k, _), v in got.items()}


def ours(binary, backend, ks, batch, steps, reps=3, env=None):
    """`asac-gpu bench-update` at one batch size and the given Ks; returns the steps/s and the
    backend's name as it printed it (for wgpu: the adapter, driver and any tuning knobs set)."""
    cmd = [binary, "bench-update", "--backend", backend, "--batch-size", str(batch),
           "--k", ",".join(map(str, ks)), "--steps", str(steps), "--reps", str(reps)]
    proc = subprocess.run(cmd, env=dict(os.environ, **(env or {})), capture_output=True, text=True)
    if proc.returncode != 0:
        fail(" ".join(cmd), proc)
    name = re.search(r"^bench-update (.*?): \w+ batch ", proc.stdout, re.M)
    return parse_ours(proc.stdout), name.group(1) if name else backend


def jax(anchor, cfgs, obs=11, platform=None, precision=None):
    """The anchor's bench(K, B, n) for each (K, B, n) in `cfgs`, in one process (each config is
    compiled once, then timed best of 3). `platform` sets JAX_PLATFORMS, `precision`
    JAX_DEFAULT_MATMUL_PRECISION ("highest": true float32 products; the default on an NVIDIA
    card is TF32 on the tensor cores)."""
    env = dict(os.environ)
    if platform:
        env["JAX_PLATFORMS"] = platform
    if precision:
        env["JAX_DEFAULT_MATMUL_PRECISION"] = precision
    args = [f"{k}x{b}x{n}" for k, b, n in cfgs]
    proc = subprocess.run([sys.executable, "-c", JAX_SNIPPET, anchor, str(obs), *args], env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        fail(f"the JAX anchor {anchor}", proc)
    devices = next((l for l in proc.stdout.splitlines() if l.startswith("jax devices:")), "")
    return parse_jax(proc.stdout), devices


def need_jax():
    probe = subprocess.run([sys.executable, "-c", "import jax"], capture_output=True)
    if probe.returncode != 0:
        sys.exit(f"error: {sys.executable} cannot import jax; run this with a Python that has it "
                 "(.deps/venv/bin/python after tools/setup.sh, or the GPU machine's python3)")
