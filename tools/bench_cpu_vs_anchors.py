"""CPU backend vs the reference implementations (anchors), on the same cores, in one run.

Rounds alternate `asac-gpu bench-update --backend cpu` (two threads, then one) with the anchors
in `../shared/anchors`: the jitted-JAX Averaged-SAC (`gpu/jax_sac.py` on CPU, its own best of 3
reps) and, where PyTorch is installed (`ASAC_SB3=1 tools/setup.sh`), the eager PyTorch
Averaged-SAC (`gpu/torch_sac.py` on CPU) and Stable-Baselines3's SAC
(`cpu/py_sb3_sac_bench.py`: `model.train` on a filled buffer; plain SAC with learned alpha, so
K = 1 only). A noisy neighbour hits every side alike; the table reports each side's best round
and the ratios. Batch 256, hidden 256x256, Hopper's dims (obs 11, act 3), K = 1 and 10.

    .deps/venv/bin/python tools/bench_cpu_vs_anchors.py [--rounds 3] [--anchors ../shared/anchors]
"""
import argparse
import os
import re
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import anchor_runs  # noqa: E402

KS = (1, 10)

TORCH_SNIPPET = r"""
import sys
src = open(sys.argv[1]).read().split("if __name__")[0]
exec(src)
OBS = 11  # Hopper's, as the other sides (the anchor's own default is 17)
for K in (%s,):
    bench(K, 256, n=200)
""" % ", ".join(map(str, KS))


def has(module):
    return subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True).returncode == 0


def torch_eager(anchor):
    out = subprocess.run([sys.executable, "-c", TORCH_SNIPPET, anchor], capture_output=True, text=True,
                         check=True).stdout
    return anchor_runs.by_k(anchor_runs.parse_jax(out))


def sb3(script):
    out = subprocess.run([sys.executable, script, "2", "256"], capture_output=True, text=True, check=True).stdout
    m = re.search(r"direct model.train\(gradient_steps=\d+, batch=256\): ([\d.]+) updates/s", out)
    return {1: float(m.group(1))} if m else {}


def ours(binary, threads):
    got, _ = anchor_runs.ours(binary, "cpu", KS, 256, 200, env={"ASAC_CPU_THREADS": str(threads)})
    return anchor_runs.by_k(got)


def jax(anchor):
    got, _ = anchor_runs.jax(anchor, [(k, 256, 200) for k in KS], platform="cpu")
    return anchor_runs.by_k(got)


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
    sides = [("ours-2t", lambda: ours(a.binary, 2)), ("jax", lambda: jax(anchor)), ("ours-1t", lambda: ours(a.binary, 1))]
    if has("torch"):
        sides.append(("torch", lambda: torch_eager(os.path.join(a.anchors, "gpu", "torch_sac.py"))))
    if has("stable_baselines3"):
        sides.append(("sb3", lambda: sb3(os.path.join(a.anchors, "cpu", "py_sb3_sac_bench.py"))))
    best = {name: {k: 0.0 for k in KS} for name, _ in sides}
    for r in range(a.rounds):
        for name, f in sides:
            got = f()
            print(f"round {r + 1} {name}: " + "  ".join(f"K={k} {got.get(k, 0):.1f}" for k in KS if k in got),
                  flush=True)
            for k in KS:
                best[name][k] = max(best[name][k], got.get(k, 0.0))
    others = [n for n, _ in sides if not n.startswith("ours")]
    print(f"\nbest of {a.rounds} rounds, gradient steps/s (batch 256, hidden 256x256, obs 11, act 3), "
          f"{os.cpu_count()} cores")
    print("| K | CPU backend, 2 threads | CPU backend, 1 thread | " + " | ".join(others) + " | "
          + " | ".join(f"2 threads / {n}" for n in others) + " |")
    print("|---" * (3 + 2 * len(others)) + "|")
    for k in KS:
        o = best["ours-2t"][k]
        cells = [f"{best[n][k]:.1f}" if best[n][k] else "—" for n in others]
        ratios = [f"{o / best[n][k]:.2f}" if best[n][k] else "—" for n in others]
        print(f"| {k} | {o:.1f} | {best['ours-1t'][k]:.1f} | " + " | ".join(cells) + " | " + " | ".join(ratios) + " |")


if __name__ == "__main__":
    main()
