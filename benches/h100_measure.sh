#!/bin/bash
# The GPU measurement of benches/NOTES.md and the README (run 2026-12-13 on an H100 80GB HBM3,
# device tool, ~2 minutes): GPU tests with the parity messages, the wgpu update throughput of
# this build against a previous one (asac-gpu-base) and the batch/K sweep, a per-kernel profile,
# the dispatch floor (tiny networks), end-to-end Hopper-v5 with 64 envs, then the jitted-JAX
# anchor in the same call, at its default precision (TF32) and in float32.
#
# Prepare here (repo root; .device/ is git-ignored; ../shared/tools/device-prep.sh fills .gl/):
#   cargo build --release && strip -o .device/h100/asac-gpu target/release/asac-gpu
#   (the build to compare against, stripped, as .device/h100/asac-gpu-base)
#   cargo test --release --no-run --test gpu_backend --test learner_gpu --test gpu_dense --test gpu_backend_parity
#   for t in gpu_backend learner_gpu gpu_dense gpu_backend_parity; do
#     strip -o .device/h100/$t "$(ls -t target/release/deps/$t-* | grep -v '\.d$' | head -1)"; done
#   mkdir -p .device/anchors && cp ../shared/anchors/gpu/jax_sac.py .device/anchors/
#   cp benches/h100_measure.sh .device/c.sh
# Run (device tool): command `bash .device/c.sh`, carry
#   [".gl", ".device/h100", ".device/anchors", ".device/c.sh", ".deps/mujoco/lib", ".deps/assets"].
for f in .gl/*.deb; do dpkg -x $f /; done; ldconfig
export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
export LD_LIBRARY_PATH=$PWD/.deps/mujoco/lib:${LD_LIBRARY_PATH:-}
export XDG_RUNTIME_DIR=/tmp ASAC_DEPS_DIR=$PWD/.deps
D=.device/h100; N=$D/asac-gpu; B=$D/asac-gpu-base
{ nvidia-smi -L; $N info 2>&1 | grep -v XDG; } > $OUT/info.txt
export ASAC_REQUIRE_GPU=1
{ for t in gpu_dense gpu_backend learner_gpu; do echo "== $t"; timeout 60 $D/$t -q 2>&1 | grep -E "test result|FAILED|panicked"; done
  echo "== gpu_backend_parity"; timeout 60 $D/gpu_backend_parity --nocapture --test-threads 1 2>&1 | grep -v -i "warn\|XDG" | tail -70; } > $OUT/tests.txt 2>&1
unset ASAC_REQUIRE_GPU
bu() { timeout 40 "$@" 2>&1 | grep -E "bench-update|µs|rror|panic"; }
{
bu $N bench-update --backend wgpu --steps 300 --batch-size 256 --k 1,5,10,20
bu $B bench-update --backend wgpu --steps 300 --batch-size 256 --k 1,10
# Builds before session 7 push a snapshot every timed step; the same definition for this build:
bu $N bench-update --backend wgpu --steps 300 --batch-size 256 --k 1,10 --snapshot-interval 1
bu $N bench-update --backend wgpu --steps 200 --batch-size 1024 --k 1,10
bu $N bench-update --backend wgpu --steps 100 --batch-size 4096 --k 1,10
bu $N bench-update --backend wgpu --steps 300 --batch-size 256 --k 10 --algo sac-v2
echo "FLOOR (the same dispatches on 32-wide networks: launch cost, almost no arithmetic)"
bu $N bench-update --backend wgpu --steps 400 --hidden 32,32 --batch-size 32 --k 1,10
echo PROFILE; ASAC_PROFILE=1 timeout 40 $N bench-update --backend wgpu --steps 100 --reps 1 --batch-size 256 --k 10 2>&1 | grep -v -i warn | tail -28
} > $OUT/wgpu.txt 2>&1
timeout 80 $N train --env Hopper-v5 --num-envs 64 --backend wgpu --total-steps 40000 --warmup-steps 10000 --eval-every 0 --eval-episodes 5 --checkpoint-every 0 --out /tmp/h64 2>&1 | grep -v -i warn | tail -4 > $OUT/train_h64.txt
cp /tmp/h64/perf.csv $OUT/train_h64_perf.csv
# The same with the fixed 256-dispatch submits of session 6 (A/B of the early submits):
ASAC_FIRST_SUBMIT=256 timeout 80 $N train --env Hopper-v5 --num-envs 64 --backend wgpu --total-steps 40000 --warmup-steps 10000 --eval-every 0 --eval-episodes 5 --checkpoint-every 0 --out /tmp/h64b 2>&1 | grep -v -i warn | tail -4 >> $OUT/train_h64.txt
timeout 100 python3 .device/anchors/jax_sac.py 11 2>&1 | grep jax-scan > $OUT/jax.txt
# The anchor's products in true float32 (its default on this card is TF32 on the tensor cores).
JAX_DEFAULT_MATMUL_PRECISION=highest timeout 100 python3 .device/anchors/jax_sac.py 11 2>&1 | grep jax-scan > $OUT/jax_f32.txt
cat $OUT/*.txt | tail -150
