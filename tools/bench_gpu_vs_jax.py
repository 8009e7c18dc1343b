"""The wgpu backend's gradient steps/s against the jitted-JAX anchor on the same GPU, in one run.

Issue 4's measurement: `asac-gpu bench-update --backend wgpu --hidden 256,256` (SAC-v1, Hopper's
dims: obs 11, act 3) and `../shared/anchors/gpu/jax_sac.py` (the same update, fully jitted, replay
on the device) at each (K, batch), in alternating rounds, the anchor both at its default
precision (on an NVIDIA card XLA computes float32 products as TF32 on the tensor cores) and with
`JAX_DEFAULT_MATMUL_PRECISION=highest` (true float32, the arithmetic ours does). Prints each
round, then a table of each side's best round and the ratios.

    python3 tools/bench_gpu_vs_jax.py [--configs 10x256,1x256,...] [--rounds 2]
        [--precisions default,highest] [--binary target/release/asac-gpu] [--anchors ../shared/anchors]

`--backend cpu` runs the same comparison on the CPU (JAX on its CPU platform), which is what
`bench_cpu_vs_anchors.py` does with more anchors. Each JAX config is compiled once per round
(seconds each on a GPU); `--configs 10x256` alone is the headline number.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import anchor_runs  # noqa: E402

DEFAULT_CONFIGS = "10x256,1x256,5x256,20x256,10x1024,1x1024,10x4096,1x4096"


def parse_configs(text):
    """"10x256,1x1024" -> [(10, 256), (1, 1024)], in order, without repeats."""
    out = []
    for item in filter(None, (c.strip() for c in text.split(","))):
        try:
            k, b = (int(x) for x in item.lower().split("x"))
        except ValueError:
            sys.exit(f"error: --configs item '{item}' is not KxBATCH (e.g. 10x256)")
        if k < 1 or b < 1:
            sys.exit(f"error: --configs item '{item}': K and the batch must be at least 1")
        if (k, b) not in out:
            out.append((k, b))
    if not out:
        sys.exit("error: --configs is empty; give e.g. 10x256")
    return out


def ours_steps(batch):
    """Timed steps per rep: 400 at batch 256 (as benches/h100_measure.sh), 100 from 1 024 on."""
    return max(100, 102_400 // batch)


def record(best, label, got):
    """Print one side's round and keep each pair's best."""
    print(f"{label}: " + "  ".join(f"K={k} B={b} {v:.1f}" for (k, b), v in sorted(got.items())), flush=True)
    for key, v in got.items():
        best[key] = max(best.get(key, 0.0), v)


def table(cfgs, best, sides):
    """Markdown rows: K, batch, ours, then each anchor side and ours ÷ it."""
    head = "| K | batch | asac-gpu | " + " | ".join(f"{s} | ÷ {s}" for s in sides) + " |"
    rows = [head, "|---" * (3 + 2 * len(sides)) + "|"]
    for k, b in cfgs:
        o = best["ours"].get((k, b), 0.0)
        cells = [f"{o:.0f}" if o else "—"]
        for s in sides:
            v = best[s].get((k, b), 0.0)
            cells += [f"{v:.0f}" if v else "—", f"{o / v:.2f}" if (o and v) else "—"]
        rows.append(f"| {k} | {b} | " + " | ".join(cells) + " |")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default=DEFAULT_CONFIGS, help="KxBATCH list (default: %(default)s)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--precisions", default="default,highest",
                    help="the anchor's JAX_DEFAULT_MATMUL_PRECISION per side, 'default' leaving it unset")
    ap.add_argument("--backend", default="wgpu", choices=["wgpu", "cpu"])
    ap.add_argument("--binary", default="target/release/asac-gpu")
    ap.add_argument("--anchors", default=os.environ.get("ASAC_ANCHORS", "../shared/anchors"))
    ap.add_argument("--jax-steps", type=int, default=1000, help="the anchor's scan length per timed rep")
    a = ap.parse_args()
    cfgs = parse_configs(a.configs)
    if a.rounds < 1:
        sys.exit("error: --rounds must be at least 1")
    precisions = [p.strip() for p in a.precisions.split(",") if p.strip()]
    bad = [p for p in precisions if p not in ("default", "high", "highest")]
    if bad:
        sys.exit(f"error: --precisions takes default, high or highest, not {', '.join(bad)}")
    anchor = os.path.join(a.anchors, "gpu", "jax_sac.py")
    if not os.path.exists(anchor):
        sys.exit(f"error: no JAX anchor at {anchor}; pass --anchors DIR (the folder holding gpu/jax_sac.py)")
    if not os.path.exists(a.binary):
        sys.exit(f"error: no {a.binary}; build it with `cargo build --release` or pass --binary")
    anchor_runs.need_jax()
    platform = "cpu" if a.backend == "cpu" else None
    batches = sorted({b for _, b in cfgs})
    sides = [f"JAX {p}" for p in precisions]
    best = {s: {} for s in ["ours"] + sides}
    for r in range(1, a.rounds + 1):
        for b in batches:
            ks = [k for k, bb in cfgs if bb == b]
            got, name = anchor_runs.ours(a.binary, a.backend, ks, b, ours_steps(b))
            record(best["ours"], f"round {r} asac-gpu {name}", got)
        for p, s in zip(precisions, sides):
            jcfgs = [(k, b, a.jax_steps) for k, b in cfgs]
            got, devices = anchor_runs.jax(anchor, jcfgs, platform=platform,
                                           precision=None if p == "default" else p)
            record(best[s], f"round {r} {s} ({devices})", got)
    print(f"\nbest of {a.rounds} rounds, gradient steps/s (SAC-v1, hidden 256x256, obs 11, act 3; "
          f"asac-gpu --backend {a.backend})")
    print("\n".join(table(cfgs, best, sides)))


if __name__ == "__main__":
    main()
