#!/bin/bash
# The GPU measurement of benches/NOTES.md and the README (device tool, one H100, ≈ 8 minutes):
# this build against OFF (the same binary with session 8's eight layout knobs off: the kernels of
# 534c030) and a base build, alternating; each knob alone (session 9's ASAC_SUBGROUPS=0 too); the
# jitted-JAX anchor in the same call, at its default precision (TF32) and in float32; the GPU
# learner tests; the batch/K sweep; end to end Hopper-v5 with 64 envs (with and without the early
# submits); the device's span per step against the wall time (is a step the card's or the
# host's?); a per-kernel profile.
# Most important first; every part is written under $OUT as it finishes, so a call cut short
# still returns the first parts.
# `bash .device/c.sh short` (≈ 2.5 min) runs the headline (against JAX, the previous build and
# the joins off), the spans and the probe only, for a call with little device time left.
# `bash .device/c.sh defaults` (≈ 4 min) A/Bs session 21's defaults and runs the issue's sweep;
# `bash .device/c.sh profile` (≈ 1.5 min) the per-kernel device time at 256, 1 024 and the floor;
# `bash .device/c.sh forward` (≈ 1 min) runs forward_probe with the SM clock sampled, at the
# defaults and with the thin head's skew off (ASAC_MLP_HSK=0); `bash .device/c.sh backward`
# (≈ 1 min) runs backward_probe at the defaults and in k order (ASAC_KGROUPS=0), and a profile.
# `bash .device/c.sh forwards` (≈ 1 min, session 27) profiles the step with its forwards apart.
# `bash .device/c.sh sw [KNOB=0]` (≈ 3 min, session 27) A/Bs one branch per staged share (ASAC_MLP_SW=0: per
# four loads). `bash .device/c.sh sweep` (≈ 3 min) the issue's sweep beside the anchor, end to end, the GPU tests.
# `bash .device/c.sh wide` (≈ 5 min, session 27) A/Bs the wide rule's grid (ASAC_MLP_WIDE_AT=96:
# the batch-256 target sets at 32 × 8; =0: the rule off, K = 20's target sets at 16 × 16), runs
# the issue's sweep (K = 1, 5, 10, 20 at batch 256; batch 1 024 and 4 096 at K = 10) with the
# anchor at the same shapes in TF32 and at 256 in float32, a profile, and end to end.
# `bash .device/c.sh kgroups` (≈ 4.5 min) A/Bs sessions 22–23's k groups (the default: the thin ones) against ASAC_KGROUPS=0|1.
# `bash .device/c.sh first` (≈ 6–7 min with the previous build beside it) runs only what NOTES'
# "What remains" asks of the next card first: this build against JAX at 256 with the joins of
# sessions 18–20 A/B'd, and against the previous session's build where device_prep.sh --prev made
# one (at 256, at the floor and for SAC-v2), coop_probe (its k-group rows, device / host columns
# and grid-barrier rows), the span against the wall at batch 256 and at the 32-wide floor, the
# k-split A/B at 1 024 / 4 096 and JAX there, end to end (Hopper-v5, 64 envs).
#
# Prepare here: `benches/device_prep.sh` (add `--base REV` for the full run's base build; b028d89
# until a later build has been measured) builds and strips asac-gpu, coop_probe and learner_gpu
# into the git-ignored .device/h100, copies the JAX anchor and this script (as .device/c.sh), runs
# ../shared/tools/device-prep.sh for .gl/, and prints the carry list and its size.
# (tools/bench_gpu_vs_jax.py runs the plain this-build-vs-JAX table alone, ratios included.)
# Run (device tool): command `bash .device/c.sh`, carry
#   [".gl", ".device/h100", ".device/anchors", ".device/c.sh", ".deps/mujoco/lib", ".deps/assets"].
for f in .gl/*.deb; do dpkg -x $f /; done; ldconfig
export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
export LD_LIBRARY_PATH=$PWD/.deps/mujoco/lib:${LD_LIBRARY_PATH:-}
export XDG_RUNTIME_DIR=/tmp ASAC_DEPS_DIR=$PWD/.deps
D=.device/h100; N=$D/asac-gpu; B=$D/asac-gpu-base; P=$D/asac-gpu-prev
{ nvidia-smi -L; nvidia-smi --query-gpu=driver_version --format=csv; $N info 2>&1 | grep -v XDG; } > $OUT/info.txt 2>&1
W="--backend wgpu --steps 400 --reps 3 --batch-size 256"
MLP="ASAC_MLP_QUAD=0 ASAC_MLP_PAD=0 ASAC_MLP_WT=0 ASAC_MLP_WV=0 ASAC_MLP_HSK=0"; DEN="ASAC_DENSE_AV=0 ASAC_DENSE_BV=0 ASAC_DENSE_DW=0 ASAC_DENSE_PAD=0"
OFF="$MLP $DEN"
# The joins of sessions 18–20 off (src/backend/wgpu/held.rs, and the sample in its forward's
# dispatch, mlp.rs): SAC-v1 14 dispatches per step (from 10), SAC-v2 17 (from 10). The head
# join is off by default since session 21 (`ASAC_HEAD_JOIN=1` on: 9).
JOINS_OFF="ASAC_FORWARD_SAMPLE=0 ASAC_LOSS_SOFT=0 ASAC_TANH_JOIN=0 ASAC_SAMPLE_PAIR=0 ASAC_ALPHA_JOIN=0 ASAC_EXP_JOIN=0 ASAC_GATHER_JOIN=0 ASAC_HEAD_JOIN=0"
# bench-update with the environment assignments in $1 ("X=1" for none).
bu() { local e="$1"; shift; env $e timeout 40 "$@" 2>&1 | grep -E "bench-update|µs|rror|panic"; }
# The anchor's bench() at chosen (K, batch) pairs: "10x256 1x256".
jx() { timeout 120 python3 - "$@" <<'PY' 2>&1 | grep jax-scan
import sys; sys.path.insert(0, '.device/anchors'); cfgs = [tuple(map(int, a.split('x'))) for a in sys.argv[1:]]
sys.argv = ['jax_sac.py', '11']
import jax_sac as j
for K, B in cfgs:
    j.bench(K, B)
PY
}
# A per-kernel profile at batch 256 with the environment assignments in $1 ("X=1" for none) and
# K = $2 (default 10), the warnings dropped.
pf() { env $1 ASAC_PROFILE=1 timeout 60 $N bench-update --backend wgpu --steps 100 --reps 1 --batch-size 256 --k ${2:-10} 2>&1 | grep -v -i warn; }
sp() { env "$@" 2>&1 | grep -E "bench-update|device|rror|panic"; }
# End to end: Hopper-v5, 64 envs, 40 000 env steps (10 000 warm-up) with binary $1.
e2e() { timeout 60 "$@" train --env Hopper-v5 --num-envs 64 --backend wgpu --total-steps 40000 --warmup-steps 10000 --eval-every 0 --eval-episodes 5 --checkpoint-every 0 --out /tmp/h64_$RANDOM 2>&1 | grep -v -i warn | tail -4; }
# The device's span per step (and the host's submit split) at batch 256 and at the 32-wide
# floor, against the floor's unprofiled rate.
spans() {
  echo "-- span 256"; sp ASAC_PROFILE=span timeout 40 $N bench-update --backend wgpu --steps 400 --reps 1 --batch-size 256 --k 10
  echo "-- floor, unprofiled"; bu X=1 $N bench-update --backend wgpu --steps 400 --reps 2 --hidden 32,32 --batch-size 32 --k 10
  echo "-- span floor"; sp ASAC_PROFILE=span timeout 40 $N bench-update --backend wgpu --steps 400 --reps 1 --hidden 32,32 --batch-size 32 --k 10
}
# The issue's sweep at this build's defaults (K = 1, 5, 10, 20 at batch 256; 1 024 and 4 096 at
# K = 10), the anchor at the same shapes (TF32) and at 256 in float32 (highest).
issue_sweep() {
  echo "-- $(date +%T) the sweep at 256"; bu X=1 $N bench-update $W --k 1,5,10,20
  echo "-- $(date +%T) batch 1 024 and 4 096"; bu X=1 $N bench-update --backend wgpu --steps 200 --reps 2 --batch-size 1024 --k 10
  bu X=1 $N bench-update --backend wgpu --steps 100 --reps 2 --batch-size 4096 --k 10
  echo "-- $(date +%T) JAX (default: TF32)"; jx 1x256 5x256 10x256; jx 20x256 10x1024 10x4096
  echo "-- $(date +%T) JAX, JAX_DEFAULT_MATMUL_PRECISION=highest (float32)"; JAX_DEFAULT_MATMUL_PRECISION=highest jx 10x256 1x256
}
if [ "${1:-}" = short ]; then
  # ≈ 2.5 min, for a call with little device time left: the headline against JAX at 256, the
  # span and the host's submit split at 256 and at the 32-wide floor, then the probe.
  { echo "-- this build"; bu X=1 $N bench-update $W --k 10; echo "-- JAX"; jx 10x256
    if [ -x $P ]; then echo "-- the previous build ($(cat $P.rev 2>/dev/null)), then this one again"; bu X=1 $P bench-update $W --k 10; bu X=1 $N bench-update $W --k 10; fi
    echo "-- $JOINS_OFF"; bu "$JOINS_OFF" $N bench-update $W --k 10; } > $OUT/1headline.txt 2>&1
  spans > $OUT/2span.txt 2>&1
  timeout 60 $D/coop_probe > $OUT/3probe.txt 2>&1
  cat $OUT/*.txt | tail -120
  exit 0
fi
if [ "${1:-}" = profile ]; then
  # ≈ 1.5 min: where the card's time per step goes, kernel by kernel (a timestamp after every
  # dispatch), at batch 256 (SAC-v1 and SAC-v2, K = 10), at 1 024 (the k-split) and at the
  # 32-wide floor; the span and the unprofiled rate beside each.
  pr() { echo "-- $*"; bu X=1 $N bench-update --backend wgpu --steps 400 --reps 2 "$@"
    sp ASAC_PROFILE=span timeout 40 $N bench-update --backend wgpu --steps 400 --reps 1 "$@"
    ASAC_PROFILE=1 timeout 60 $N bench-update --backend wgpu --steps 100 --reps 1 "$@" 2>&1 | grep -v -i warn | tail -30; }
  { pr --batch-size 256 --k 10; pr --batch-size 256 --k 10 --algo sac-v2
    pf ASAC_HEAD_JOIN=1 | tail -30
  } > $OUT/1profile256.txt 2>&1
  { pr --batch-size 1024 --k 10; pr --batch-size 32 --hidden 32,32 --k 10; } > $OUT/2profile_other.txt 2>&1
  cat $OUT/*.txt | tail -250
  exit 0
fi
if [ "${1:-}" = forward ]; then
  # ≈ 1 min (sessions 24–27): what bounds the fused MLP forward (benches/forward_probe.rs: rows,
  # depth, width, head, the K-set target) with the SM clock sampled all along, at the defaults
  # and with the thin head's skew off (ASAC_MLP_HSK=0). (Session 27 measured the deep and wide
  # rules and the heads apart in the step and settled them: benches/NOTES.md.)
  nvidia-smi --query-gpu=timestamp,clocks.sm,clocks.mem,power.draw,utilization.gpu --format=csv,noheader -lms 250 > $OUT/0clocks.txt 2>&1 &
  smi=$!
  { for e in X=1 ASAC_MLP_HSK=0; do
      echo "-- $(date +%T) forward_probe $e"; env $e timeout 60 $D/forward_probe 2>&1 | grep -v -i warn; done; } > $OUT/1forward.txt 2>&1
  kill $smi 2>/dev/null
  cat $OUT/1*.txt | tail -120; echo "-- clocks (SM MHz): $(cut -d, -f2 $OUT/0clocks.txt | sort | uniq -c | sort -rn | head -8 | tr '\n' ';')"
  exit 0
fi
if [ "${1:-}" = backward ]; then
  # ≈ 1 min (sessions 26–27): what inside each backward op costs (benches/backward_probe.rs: the
  # trainer's ops beside their weight and data gradients alone) at the defaults and in k order
  # (ASAC_KGROUPS=0); a profile of the step at 256.
  { for e in X=1 ASAC_KGROUPS=0; do echo "-- $(date +%T) backward_probe $e"; env $e timeout 60 $D/backward_probe 2>&1 | grep -v -i warn; done; } > $OUT/1backward.txt 2>&1
  { echo "-- profile"; pf X=1 | tail -16; } > $OUT/2profile.txt 2>&1
  cat $OUT/[12]*.txt | tail -120
  exit 0
fi
if [ "${1:-}" = forwards ]; then
  # ≈ 1 min (session 27): where the step's two fused forwards' time goes — the 4-set one (the
  # critics on (s, a), π with its sample, V: 32 × 4 workgroups of 8 rows, ≈ 45 µs) takes twice
  # forward_probe's single network on the same grid (1 024 rows, 22.8 µs). A profile at 256,
  # K = 10 (and K = 1) at the defaults, each forward in its own dispatch (ASAC_MLP_MERGE=0), the
  # sample in its own (ASAC_FORWARD_SAMPLE=0), and both.
  for e in X=1 ASAC_MLP_MERGE=0 ASAC_FORWARD_SAMPLE=0 "ASAC_MLP_MERGE=0 ASAC_FORWARD_SAMPLE=0"; do for k in 10 1; do
    echo "-- profile K = $k, $e"; pf "$e" $k | grep -E "µs|steps/s" | tail -22; done; done > $OUT/1forwards.txt 2>&1
  cat $OUT/1forwards.txt | tail -200
  exit 0
fi
if [ "${1:-}" = sw ]; then
  # ≈ 3 min (session 27): one branch on the binding per staged share — the fused MLP's hidden
  # tiles and head staging (mlp.wgsl SW) — against the knob given as $2 (default
  # ASAC_MLP_SW=0; the dense products' tiles the same way measured ±0 and were not kept): forward_probe's
  # step's-first-forward rows and backward_probe (each checks its values against the CPU), the
  # step at 256 (K = 1, 10) in alternating rounds and SAC-v2, a profile of each.
  off=${2:-ASAC_MLP_SW=0}
  { for e in X=1 $off; do echo "-- $(date +%T) forward_probe $e"; env $e timeout 60 $D/forward_probe 2>&1 | grep -v -i warn | tail -8
      echo "-- $(date +%T) backward_probe $e"; env $e timeout 60 $D/backward_probe 2>&1 | grep -v -i warn | tail -18; done; } > $OUT/1probe.txt 2>&1
  { for r in 1 2 3; do for e in X=1 $off; do echo "-- $(date +%T) round $r: $e"; bu "$e" $N bench-update $W --k 1,10; done; done
    for e in X=1 $off; do echo "-- $(date +%T) $e"; bu "$e" $N bench-update $W --k 10 --algo sac-v2; done; } > $OUT/2ab.txt 2>&1
  { for e in X=1 $off; do echo "-- profile $e"; pf $e | grep -E "µs" | head -12; done; } > $OUT/3profile.txt 2>&1
  cat $OUT/[123]*.txt | tail -150
  exit 0
fi
if [ "${1:-}" = sweep ]; then
  # ≈ 3 min (session 27): the issue's sweep at this build's defaults (K = 1, 5, 10, 20 at batch
  # 256; 1 024 and 4 096 at K = 10) with the anchor at the same shapes (TF32) and at 256 in
  # float32 (highest); end to end (Hopper-v5, 64 envs); the GPU learner tests.
  { issue_sweep; echo "-- $(date +%T) this build again at 256"; bu X=1 $N bench-update $W --k 1,10; } > $OUT/1sweep.txt 2>&1
  { echo "-- end to end"; e2e $N; } > $OUT/2e2e.txt 2>&1
  { echo "== learner_gpu"; ASAC_REQUIRE_GPU=1 timeout 120 $D/learner_gpu 2>&1 | grep -E "test result|FAILED|panicked"; } > $OUT/3tests.txt 2>&1
  cat $OUT/[123]*.txt | tail -120
  exit 0
fi
if [ "${1:-}" = wide ]; then
  # ≈ 5 min (session 27): the wide rule's grid — ASAC_MLP_WIDE_AT=96 (the batch-256 step's 12
  # target-and-critic sets at 32 × 8, 96 workgroups, instead of 16 × 16, 192) and =0 (the rule
  # off: K = 20's 22 sets at 16 × 16 instead of 32 × 8) — in alternating rounds at 256 (K = 10,
  # 20) and for SAC-v2; a profile at 256 with each; the issue's sweep at the defaults (K = 1, 5,
  # 10, 20 at 256; 1 024 and 4 096 at K = 10) with the anchor at the same shapes (TF32) and at
  # 256 in float32 (highest); end to end (Hopper-v5, 64 envs).
  { for r in 1 2 3; do for e in X=1 ASAC_MLP_WIDE_AT=96 ASAC_MLP_WIDE_AT=0; do echo "-- $(date +%T) round $r: $e"; bu "$e" $N bench-update $W --k 10,20; done; done
    for e in X=1 ASAC_MLP_WIDE_AT=96; do echo "-- $(date +%T) $e"; bu "$e" $N bench-update $W --k 10 --algo sac-v2; done; } > $OUT/1ab.txt 2>&1
  { for e in X=1 ASAC_MLP_WIDE_AT=96; do echo "-- profile $e"; pf $e | tail -14; done; } > $OUT/2profile.txt 2>&1
  issue_sweep > $OUT/3sweep.txt 2>&1
  { echo "-- end to end"; e2e $N; } > $OUT/4e2e.txt 2>&1
  cat $OUT/[1234]*.txt | tail -200
  exit 0
fi
if [ "${1:-}" = kgroups ]; then
  # ≈ 4.5 min (sessions 22–23): the backward products' ranged order and k-group tiling — the
  # default since session 23, only the thin products (ASAC_KGROUP_SPREAD=0: the heads' dispatches
  # ungrouped) — against k order (ASAC_KGROUPS=0), all products ranged (=1; the wide forms off)
  # and the previous build (device_prep.sh --prev), alternating, at batch 256
  # (K = 10, K = 1, SAC-v2) and 1 024, with the anchor's bench(10, 256) beside; a profile of each
  # at 256; the GPU learner's k-group test on the card; then the rounds' fastest variant's sweep.
  { for r in 1 2 3; do for e in X=1 ASAC_KGROUPS=0 ASAC_KGROUP_SPREAD=0 ASAC_KGROUPS=1; do echo "-- round $r: $e"; bu "$e" $N bench-update $W --k 10; done
      if [ -x $P ]; then echo "-- round $r: the previous build ($(cat $P.rev 2>/dev/null))"; bu X=1 $P bench-update $W --k 10; fi; done
    for e in X=1 ASAC_KGROUPS=0; do echo "-- $e"; bu "$e" $N bench-update $W --k 1; bu "$e" $N bench-update $W --k 10 --algo sac-v2
      bu "$e" $N bench-update --backend wgpu --steps 200 --reps 2 --batch-size 1024 --k 10; done
    for r in 1 2; do for e in X=1 ASAC_MLP_HSK=0; do echo "-- $(date +%T) Ant's shape (27 → 8), round $r: $e"; bu "$e" $N bench-update $W --k 10 --obs-dim 27 --act-dim 8; done; done
    echo "-- JAX"; jx 10x256; } > $OUT/1kgroups.txt 2>&1
  { for e in X=1 ASAC_KGROUPS=0; do echo "-- profile $e"; pf $e | tail -30; done; } > $OUT/2profile.txt 2>&1
  { echo "== learner_gpu kgroups"; ASAC_REQUIRE_GPU=1 timeout 60 $D/learner_gpu -q kgroups 2>&1 | grep -E "test result|FAILED|panicked"; } > $OUT/3tests.txt 2>&1
  # The rounds' fastest variant of this build at 256 (highest mean), then the issue's sweep and
  # end to end with it, and the anchor at the sweep's other shapes: the issue's table in the same
  # call if the k groups win.
  best=$(awk '/^-- round/ { e = ($0 ~ /previous/) ? "" : substr($0, index($0, ": ") + 2); next }
    /gradient steps\/s/ && e != "" { for (i = 2; i <= NF; i++) if ($i == "gradient" && $(i + 1) == "steps/s") { s[e] += $(i - 1); n[e]++ }; e = "" }
    END { for (k in s) print s[k] / n[k], k }' $OUT/1kgroups.txt | sort -rn | head -1 | cut -d' ' -f2-)
  { echo "-- the sweep with the rounds' fastest: ${best:=X=1}"; bu "$best" $N bench-update $W --k 1,5,20
    bu "$best" $N bench-update --backend wgpu --steps 200 --reps 2 --batch-size 1024 --k 1
    bu "$best" $N bench-update --backend wgpu --steps 60 --reps 2 --batch-size 4096 --k 1,10
    echo "-- JAX"; jx 1x256 10x1024 10x4096
    echo "-- end to end ($best)"; (export $best; e2e $N); } > $OUT/4sweep.txt 2>&1
  cat $OUT/*.txt | tail -200
  exit 0
fi
if [ "${1:-}" = defaults ]; then
  # ≈ 4 min: session 21's defaults (the k-split from k = 1 024, the head join off) against the
  # old ones (ASAC_SPLIT_K=0 ASAC_HEAD_JOIN=1) alternating at 256, 1 024, 2 048, 4 096; the
  # issue's sweep (K = 1, 5, 20 at 256; K = 1, 10 at 1 024 and 4 096; SAC-v2) and the anchor's
  # whole sweep beside it; the GPU learner tests; end to end.
  OLD="ASAC_SPLIT_K=0 ASAC_HEAD_JOIN=1"
  { for r in 1 2; do for e in X=1 "$OLD"; do echo "-- round $r: $e"; bu "$e" $N bench-update $W --k 10
      bu "$e" $N bench-update --backend wgpu --steps 200 --reps 2 --batch-size 1024 --k 10
      bu "$e" $N bench-update --backend wgpu --steps 100 --reps 2 --batch-size 2048 --k 10
      bu "$e" $N bench-update --backend wgpu --steps 60 --reps 2 --batch-size 4096 --k 10; done; done
    echo "-- ASAC_HEAD_JOIN=1 alone, then the build, at 256"; bu ASAC_HEAD_JOIN=1 $N bench-update $W --k 10; bu X=1 $N bench-update $W --k 10
  } > $OUT/1defaults.txt 2>&1
  { bu X=1 $N bench-update $W --k 1,5,20
    bu X=1 $N bench-update --backend wgpu --steps 200 --reps 2 --batch-size 1024 --k 1
    bu X=1 $N bench-update --backend wgpu --steps 60 --reps 2 --batch-size 4096 --k 1
    bu X=1 $N bench-update $W --k 10 --algo sac-v2
    echo "-- JAX, the anchor's sweep"; timeout 150 python3 .device/anchors/jax_sac.py 11 2>&1 | grep jax-scan; } > $OUT/2sweep.txt 2>&1
  { echo "== learner_gpu"; ASAC_REQUIRE_GPU=1 timeout 90 $D/learner_gpu -q 2>&1 | grep -E "test result|FAILED|panicked"; } > $OUT/3tests.txt 2>&1
  { echo "-- end to end, this build"; e2e $N; } > $OUT/4train.txt 2>&1
  cat $OUT/*.txt | tail -200
  exit 0
fi
if [ "${1:-}" = first ]; then
  { echo "-- this build"; bu X=1 $N bench-update $W --k 1,10; echo "-- JAX"; jx 10x256 1x256
    echo "-- this build, again"; bu X=1 $N bench-update $W --k 10
    if [ -x $P ]; then
      echo "-- the previous build ($(cat $P.rev 2>/dev/null)) alternating with this one, at 256 and at the floor, SAC-v1 then SAC-v2"
      for x in $P $N $P $N; do bu X=1 $x bench-update $W --k 10; bu X=1 $x bench-update --backend wgpu --steps 400 --reps 2 --hidden 32,32 --batch-size 32 --k 10; done
      for x in $P $N; do bu X=1 $x bench-update $W --k 10 --algo sac-v2; done
    fi
    echo "-- the joins off (JOINS_OFF), alternating with this build, at 256 and at the floor; then SAC-v1's five alone (session 20's two first)"
    for e in "$JOINS_OFF" X=1 "$JOINS_OFF" X=1 ASAC_HEAD_JOIN=1 ASAC_GATHER_JOIN=0 X=1 ASAC_FORWARD_SAMPLE=0 ASAC_LOSS_SOFT=0 ASAC_TANH_JOIN=0; do bu "$e" $N bench-update $W --k 10; bu "$e" $N bench-update --backend wgpu --steps 400 --reps 2 --hidden 32,32 --batch-size 32 --k 10; done
    echo "-- SAC-v2 (10 dispatches; ASAC_HEAD_JOIN=1 9; ASAC_FORWARD_SAMPLE=0 11, the same forward groups; JOINS_OFF 17), this build and each"; for e in X=1 ASAC_HEAD_JOIN=1 ASAC_FORWARD_SAMPLE=0 "$JOINS_OFF"; do bu "$e" $N bench-update $W --k 10 --algo sac-v2; done
  } > $OUT/1headline.txt 2>&1
  timeout 60 $D/coop_probe > $OUT/1probe.txt 2>&1
  spans > $OUT/2span.txt 2>&1
  { for e in ASAC_SPLIT_K=0 ASAC_SPLIT_K=1024; do echo "-- $e"; bu $e $N bench-update --backend wgpu --steps 200 --reps 2 --batch-size 1024 --k 10
      bu $e $N bench-update --backend wgpu --steps 60 --reps 2 --batch-size 4096 --k 10; done
    echo "-- JAX 1024 / 4096"; jx 10x1024 10x4096; } > $OUT/3split.txt 2>&1
  { echo "-- end to end, this build"; e2e $N; } > $OUT/4train.txt 2>&1
  cat $OUT/*.txt | tail -200
  exit 0
fi
{
for r in 1 2; do
echo "-- round $r this build"; bu X=1 $N bench-update $W --k 1,10
echo "-- round $r this build, OFF"; bu "$OFF" $N bench-update $W --k 1,10
echo "-- round $r base"; bu X=1 $B bench-update $W --k 1,10
done
} > $OUT/wgpu.txt 2>&1
jx 10x256 1x256 > $OUT/jax.txt
# The anchor's products in true float32 (its default on this card is TF32 on the tensor cores).
JAX_DEFAULT_MATMUL_PRECISION=highest jx 10x256 > $OUT/jax_f32.txt
{ echo "== learner_gpu"; ASAC_REQUIRE_GPU=1 timeout 60 $D/learner_gpu -q 2>&1 | grep -E "test result|FAILED|panicked"; } > $OUT/tests.txt 2>&1
{
for kn in "$MLP" "$DEN" ASAC_SUBGROUPS=0 ASAC_MLP_WV=0 ASAC_MLP_WT=0 ASAC_MLP_PAD=0 ASAC_MLP_QUAD=1 ASAC_DENSE_PAD=0 ASAC_DENSE_DW=0 ASAC_DENSE_BV=0 ASAC_DENSE_AV=1; do
echo "-- this build, $kn"; bu "$kn" $N bench-update $W --k 10; done
# Builds before session 7 pushed a snapshot every timed step; the same definition for this build:
echo "-- this build, a snapshot every step"; bu X=1 $N bench-update $W --k 1,10 --snapshot-interval 1
echo "-- this build, ASAC_TARGET_JOIN=0"; bu ASAC_TARGET_JOIN=0 $N bench-update $W --k 10
echo "-- this build, $JOINS_OFF"; bu "$JOINS_OFF" $N bench-update $W --k 10
for kn in "ASAC_MLP_ROWS=32 ASAC_MLP_BK=8" ASAC_MLP_ROWS=8 ASAC_MLP_BK=8; do echo "-- this build, $kn"; bu "$kn" $N bench-update $W --k 10; done
} > $OUT/wgpu_knobs.txt 2>&1
timeout 150 python3 .device/anchors/jax_sac.py 11 2>&1 | grep jax-scan > $OUT/jax_all.txt
{
bu X=1 $N bench-update $W --k 5,20
bu X=1 $N bench-update --backend wgpu --steps 200 --batch-size 1024 --k 1,10
bu X=1 $N bench-update --backend wgpu --steps 100 --batch-size 4096 --k 1,10
echo "K-SPLIT (session 12, opt-in until timed): the weight gradients split along k from 1024 / 2048"
for r in 1 2; do
  bu ASAC_SPLIT_K=1024 $N bench-update --backend wgpu --steps 200 --batch-size 1024 --k 1,10
  bu X=1 $N bench-update --backend wgpu --steps 200 --batch-size 1024 --k 10
  bu ASAC_SPLIT_K=1024 $N bench-update --backend wgpu --steps 100 --batch-size 4096 --k 1,10
  bu ASAC_SPLIT_K=2048 $N bench-update --backend wgpu --steps 100 --batch-size 2048 --k 10
  bu X=1 $N bench-update --backend wgpu --steps 100 --batch-size 2048 --k 10
done
bu X=1 $N bench-update $W --k 10 --algo sac-v2
echo "FLOOR (the same dispatches on 32-wide networks: launch cost, almost no arithmetic)"
bu X=1 $N bench-update --backend wgpu --steps 400 --hidden 32,32 --batch-size 32 --k 1,10
} > $OUT/wgpu_sweep.txt 2>&1
{ echo "-- this build"; e2e $N; echo "-- ASAC_FIRST_SUBMIT=256 (session 6's fixed 256-dispatch submits)"; ASAC_FIRST_SUBMIT=256 e2e $N; } > $OUT/train_h64.txt 2>&1
{ echo "SPAN 256 (the device's own time per step, two timestamps per submit)"; sp ASAC_PROFILE=span timeout 40 $N bench-update --backend wgpu --steps 400 --reps 1 --batch-size 256 --k 10
  echo "SPAN floor (hidden 32, batch 32)"; sp ASAC_PROFILE=span timeout 40 $N bench-update --backend wgpu --steps 400 --reps 1 --hidden 32,32 --batch-size 32 --k 10
  echo PROFILE; ASAC_PROFILE=1 timeout 40 $N bench-update --backend wgpu --steps 100 --reps 1 --batch-size 256 --k 10 2>&1 | grep -v -i warn | tail -24
  echo "PROFILE OFF"; env $OFF ASAC_PROFILE=1 timeout 40 $N bench-update --backend wgpu --steps 100 --reps 1 --batch-size 256 --k 10 2>&1 | grep -v -i warn | tail -24
  echo "PROFILE 4096"; ASAC_PROFILE=1 timeout 60 $N bench-update --backend wgpu --steps 30 --reps 1 --batch-size 4096 --k 10 2>&1 | grep -v -i warn | tail -24
  echo "PROFILE 4096 K-SPLIT"; ASAC_SPLIT_K=1024 ASAC_PROFILE=1 timeout 60 $N bench-update --backend wgpu --steps 30 --reps 1 --batch-size 4096 --k 10 2>&1 | grep -v -i warn | tail -34; } > $OUT/profile.txt 2>&1
cat $OUT/*.txt | tail -150
