#!/usr/bin/env bash
# Fills the git-ignored .device/ with what a card call of benches/h100_measure.sh carries, in one
# command: each session starts from a fresh checkout, and the steps by hand (four builds, three
# strips, two copies) are where a call's minutes get lost. Run from anywhere in the checkout.
#
#   benches/device_prep.sh               this build: asac-gpu, coop_probe, forward_probe, backward_probe,
#                                        learner_gpu (stripped),
#                                        the JAX anchor, the measurement script as .device/c.sh
#   benches/device_prep.sh --base REV    also REV's asac-gpu as .device/h100/asac-gpu-base (the
#                                        full run compares against it; `first` and `short` do not),
#                                        built in a worktree under target/ with its own target dir
#   benches/device_prep.sh --prev REV    also REV's asac-gpu as .device/h100/asac-gpu-prev (`first`
#                                        A/Bs this build against it: the last session's head), the same way
#
# It also runs ../shared/tools/device-prep.sh (the Vulkan loader debs in .gl/) where that exists.
# At the end it prints the carry list, its size against the device tool's 64 MiB, and the command.
set -euo pipefail
top=$(git rev-parse --show-toplevel)
cd "$top"
base= prev=
while [ $# -gt 0 ]; do
  case "$1" in
    --base) base=${2:?--base needs a commit}; shift 2 ;;
    --prev) prev=${2:?--prev needs a commit}; shift 2 ;;
    -h|--help) sed -n '2,15p' "$0"; exit 0 ;;
    *) echo "device_prep.sh: unknown argument '$1' (known: --base REV, --prev REV)" >&2; exit 2 ;;
  esac
done
anchor=../shared/anchors/gpu/jax_sac.py
[ -f "$anchor" ] || { echo "device_prep.sh: $anchor is missing: the JAX anchor comes from the shared folder beside the checkout" >&2; exit 1; }
[ -f .deps/mujoco/lib/libmujoco.so.3.17.0 ] || { echo "device_prep.sh: .deps/ is not set up: run tools/setup.sh first" >&2; exit 1; }
if [ -f ../shared/tools/device-prep.sh ]; then bash ../shared/tools/device-prep.sh >/dev/null; fi
ls .gl/libvulkan1_*.deb >/dev/null 2>&1 || { echo "device_prep.sh: .gl/ holds no Vulkan loader (../shared/tools/device-prep.sh fills it)" >&2; exit 1; }

# The executable of target NAME that cargo reports for a build (its JSON messages; a bench or a
# test build makes the binary too), not a guess from file times.
executable() {
  local name=$1; shift
  cargo "$@" --locked --message-format=json \
    | jq -r --arg n "$name" 'select(.executable != null and .target.name == $n) | .executable'
}
mkdir -p .device/h100 .device/anchors
echo "device_prep: building asac-gpu, coop_probe, forward_probe, backward_probe and learner_gpu (release)"
bin=$(executable asac-gpu build --release --bin asac-gpu)
probe=$(executable coop_probe bench --no-run --bench coop_probe) # the bench profile: release
fprobe=$(executable forward_probe bench --no-run --bench forward_probe)
bprobe=$(executable backward_probe bench --no-run --bench backward_probe)
tests=$(executable learner_gpu test --release --no-run --test learner_gpu)
strip -o .device/h100/asac-gpu "$bin"
strip -o .device/h100/coop_probe "$probe"
strip -o .device/h100/forward_probe "$fprobe"
strip -o .device/h100/backward_probe "$bprobe"
strip -o .device/h100/learner_gpu "$tests"
install -m 644 "$anchor" .device/anchors/
install -m 755 benches/h100_measure.sh .device/c.sh

# REV's asac-gpu, stripped, as .device/h100/asac-gpu-NAME: built in a worktree under target/
# with its own target dir (target/NAME), and its revision written beside it.
build_rev() {
  local rev name=$2 wt=target/$2-worktree
  rev=$(git rev-parse --short "$1^{commit}")
  echo "device_prep: building the $name build $rev in $wt"
  git worktree remove --force "$wt" 2>/dev/null || { rm -rf "$wt"; git worktree prune; }
  git worktree add -q --detach "$wt" "$rev"
  ln -s "$top/.deps" "$wt/.deps" # mujoco-rs finds the library through .cargo/config.toml's relative path
  (cd "$wt" && CARGO_TARGET_DIR="$top/target/$name" cargo build --release --locked --bin asac-gpu -q)
  strip -o ".device/h100/asac-gpu-$name" "target/$name/release/asac-gpu"
  echo "$rev" > ".device/h100/asac-gpu-$name.rev"
  git worktree remove --force "$wt"
  echo "device_prep: .device/h100/asac-gpu-$name is $rev"
}
for name in base prev; do
  if [ -n "${!name}" ]; then
    build_rev "${!name}" "$name"
  elif [ -e ".device/h100/asac-gpu-$name" ]; then
    echo "device_prep: note: .device/h100/asac-gpu-$name is left from an earlier preparation ($(cat ".device/h100/asac-gpu-$name.rev" 2>/dev/null || echo "revision not recorded"))"
  fi
done

carry=(.gl .device/h100 .device/anchors .device/c.sh .deps/mujoco/lib .deps/assets)
size=$(du -scm "${carry[@]}" | tail -1 | cut -f1)
echo "device_prep: ready, $size MiB to carry (the device tool takes 64 MiB in all)"
[ "$size" -lt 64 ] || echo "device_prep: too large to carry: leave out asac-gpu-base, asac-gpu-prev or learner_gpu" >&2
printf 'carry: ["%s"' "${carry[0]}"; printf ', "%s"' "${carry[@]:1}"; echo ']'
echo 'command: bash .device/c.sh wide   (≈ 5 min: the wide rule'"'"'s grid and the issue'"'"'s sweep beside the anchor, benches/NOTES.md "What remains";'
echo '         `forward` / `backward` ≈ 1 min each (the probes); `first` ≈ 6–7 min; `short` ≈ 2.5 min; no argument: the full run, ≈ 8 min; timeout_s 600)'
