"""CPU backend vs the jitted-JAX Averaged-SAC anchor, on the same cores, in one run.

Rounds alternate `asac-gpu bench-update --backend cpu` (two threads, then one) with the anchor
(`../shared/anchors/gpu/jax_sac.py`, JAX on CPU, its own best-of-reps timing), so a noisy
neighbour hits both sides alike; the table reports each side's best round and the ratio.
Batch 256, hidden 256x256, Hopper's dims (obs 11, act 3), K = 1 and 10.

    .deps/venv/bin/python tools/bench_cpu_vs_jax.py [--rounds 3] [--anchors ../shared/anchors]
"""
import argparse
import os
import re
import subprocess
import sys

KS = (1, 10)

JAX_SNIPPET = r"""
import sys
path = sys.argv[1]
sys.argv = ["jax_sac.py", "11"]
src = open(path).read().split("if __name__")[0]
exec(src)
for K in (%s,):
    bench(K, 256, n=200, reps=3)
""" % ", ".join(map(str, KS))


def ours(binary, threads):
    env = dict(os.environ, ASAC_CPU_THREADS=str(threads))
    out = subprocess.run(
        [binary, "bench-update", "--backend", "cpu", "--k", ",".join(map(str, KS)), "--steps", "200", "--reps", "3"],
        env=env, capture_output=True, text=True, check=True).stdout
    return {int(k): float(v) for k, v in re.findall(r"K=(\d+): ([\d.]+) gradient steps/s", out)}


def jax(anchor):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", JAX_SNIPPET, anchor], env=env, capture_output=True, text=True,
                         check=True).stdout
    return {int(k): float(v) for k, v in re.findall(r"K=\s*(\d+) B=\s*256\s+updates/s=\s*([\d.]+)", out)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--anchors", default=os.environ.get("ASAC_ANCHORS", "../shared/anchors"))
    ap.add_argument("--binary", default="target/release/asac-gpu")
    a = ap.parse_args()
    anchor = os.path.join(a.anchors, "gpu", "jax_sac.py")
    if not os.path.exists(anchor):
        sys.exit(f"error: no JAX anchor at {anchor}; pass --anchors DIR (the folder holding gpu/jax_sac.py)")
    if not os.path.exists(a.binary):
        sys.exit(f"error: no {a.binary}; build it with `cargo build --release`")
    best = {name: {k: 0.0 for k in KS} for name in ("ours-2t", "ours-1t", "jax")}
    for r in range(a.rounds):
        for name, f in (("ours-2t", lambda: ours(a.binary, 2)), ("jax", lambda: jax(anchor)),
                        ("ours-1t", lambda: ours(a.binary, 1))):
            got = f()
            print(f"round {r + 1} {name}: " + "  ".join(f"K={k} {got.get(k, 0):.1f}" for k in KS), flush=True)
            for k in KS:
                best[name][k] = max(best[name][k], got.get(k, 0.0))
    print(f"\nbest of {a.rounds} rounds, gradient steps/s (batch 256, hidden 256x256, obs 11, act 3), "
          f"{os.cpu_count()} cores")
    print("| K | CPU backend, 2 threads | CPU backend, 1 thread | jitted JAX (CPU) | ratio 2 threads / JAX |")
    print("|---|---|---|---|---|")
    for k in KS:
        j = best["jax"][k]
        print(f"| {k} | {best['ours-2t'][k]:.1f} | {best['ours-1t'][k]:.1f} | {j:.1f} | "
              f"{best['ours-2t'][k] / j if j else float('nan'):.2f} |")


if __name__ == "__main__":
    main()
