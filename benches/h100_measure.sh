#!/bin/bash
# The H100 measurement of benches/NOTES.md, ready to run (not run yet: no machine came).
# Correctness of the fused kernels on the device (the GPU test binaries), then the old binary
# (HEAD before issue 4) vs the new one, fused vs --unfused, the tuning knobs, a per-kernel
# profile, a batch/K sweep, SAC-v2, and the JAX anchor.
#
# Prepare here (repo root):
#   the old binary: .device/h100/asac-gpu-base (release build of commit e72b6b2, before issue 4);
#   cargo build --release --bin asac-gpu && strip -o .device/h100/asac-gpu target/release/asac-gpu
#   cargo test --release --no-run --test gpu_backend --test learner_gpu --test gpu_dense --test gpu_backend_parity
#   for t in gpu_backend learner_gpu gpu_dense gpu_backend_parity; do
#     strip -o .device/h100/$t "$(ls -t target/release/deps/$t-* | grep -v '\.d$' | head -1)"; done
#   cp benches/h100_measure.sh .device/h100/run.sh
# Run (device tool): command `bash .device/h100/run.sh`, kind nvidia-h100-x1, carry
#   [".gl", ".device/h100", ".device/anchors", ".deps/mujoco/lib", ".deps/assets"]; ~5 minutes.
for f in .gl/*.deb; do dpkg -x $f /; done; ldconfig
export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
export LD_LIBRARY_PATH=$PWD/.deps/mujoco/lib:${LD_LIBRARY_PATH:-}
export XDG_RUNTIME_DIR=/tmp
D=.device/h100; N=$D/asac-gpu; B=$D/asac-gpu-base
nvidia-smi -L; $N info 2>&1 | grep -v XDG
{
for t in gpu_dense gpu_backend gpu_backend_parity learner_gpu; do
  echo "== $t"; timeout 100 $D/$t -q 2>&1 | grep -E "test result|FAILED|panicked|SKIP|gpu tests on" | head -8
done
} 2>&1 | tee $OUT/tests.txt
bu() { timeout 60 "$@" 2>&1 | grep -E "bench-update|µs|rror|panic"; }
{
bu $B bench-update --backend wgpu --hidden 256,256 --steps 300 --batch-size 256 --k 1,10
bu $N bench-update --backend wgpu --hidden 256,256 --steps 300 --batch-size 256 --k 1,10 --unfused
bu $N bench-update --backend wgpu --hidden 256,256 --steps 300 --batch-size 256 --k 1,10,20
for t in 64 32 16; do echo "ASAC_DENSE_TILE=$t"; ASAC_DENSE_TILE=$t bu $N bench-update --backend wgpu --hidden 256,256 --steps 300 --batch-size 256 --k 10; done
for r in 8 16 32; do echo "ASAC_MLP_ROWS=$r"; ASAC_MLP_ROWS=$r bu $N bench-update --backend wgpu --hidden 256,256 --steps 300 --batch-size 256 --k 10; done
echo "ASAC_FUSED_MLP=0"; ASAC_FUSED_MLP=0 bu $N bench-update --backend wgpu --hidden 256,256 --steps 300 --batch-size 256 --k 10
echo "PROFILE"; ASAC_PROFILE=1 bu $N bench-update --backend wgpu --hidden 256,256 --steps 100 --batch-size 256 --k 10
for bs in 1024 4096; do
  bu $B bench-update --backend wgpu --hidden 256,256 --steps 200 --batch-size $bs --k 10
  bu $N bench-update --backend wgpu --hidden 256,256 --steps 200 --batch-size $bs --k 1,10,20
done
bu $N bench-update --backend wgpu --hidden 256,256 --steps 300 --batch-size 256 --k 10 --algo sac-v2
bu $B bench-update --backend wgpu --hidden 256,256 --steps 300 --batch-size 256 --k 10 --algo sac-v2
} 2>&1 | tee $OUT/wgpu.txt
timeout 170 python3 .device/anchors/jax_sac.py 11 2>&1 | grep -v "^W\|^I" | tee $OUT/jax.txt
