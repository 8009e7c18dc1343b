#!/usr/bin/env bash
# One-command setup for asac-gpu. Idempotent and fast when already done; needs no root
# (apt steps are optional and skipped without root/apt).
#
# Provisions into the git-ignored .deps/:
#   .deps/mujoco/lib/libmujoco.so.3.17.0 (+ libmujoco.so link) and .deps/mujoco/include/mujoco/
#       taken from the PyPI wheel mujoco==3.17.0 (sha256-verified);
#   .deps/assets/*.xml  the MJCF files of gymnasium==1.4.0 (each sha256-verified);
#   .deps/venv/         (default; skipped with --no-venv or ASAC_SETUP_VENV=0) a Python venv with
#                       gymnasium[mujoco] 1.4.0 and mujoco 3.17.0 for the reference generators in tools/;
#   .deps/fixtures/gym_v5.bin.gz  (with the venv) the Gymnasium parity traces of tools/gen_reference.py,
#                       replayed by tests/env_parity.rs; regenerated when missing or older than the generator.
set -euo pipefail
top=$(cd "$(dirname "$0")/.." && pwd)
cd "$top"
deps=.deps
MUJOCO_VERSION=3.17.0
GYM_VERSION=1.4.0
LIB_SHA=23496b023ee80fb61ab71167e94bc649f9941710fde96b18bb8204fb332523ad
want_venv=${ASAC_SETUP_VENV:-1}
for a in "$@"; do
  case "$a" in
    --venv) want_venv=1 ;;
    --no-venv) want_venv=0 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) echo "setup.sh: unknown argument '$a' (known: --venv, --no-venv)" >&2; exit 2 ;;
  esac
done

# name sha256, one per line: the Gymnasium 1.4.0 assets we use (../shared/reference/gymnasium-mujoco.md §2)
ASSETS="hopper.xml 3ce93a055ffdcd83c0c701d2400768e40d2cbb9532f3c4ae33377c27f8b39f9e
walker2d_v5.xml 6bed53a6cc3ca73c4fe8ac3486d3b4228927264a6454f4ef16d3eed3c58bc09d
half_cheetah.xml 11797a5d69e8ac955e89ca6fdd3a0087f1c990094fda401ac51420de1b6c5494
ant.xml cd5f83ef0ea35b0969e65d360c5bacd5b74ccaef6b27e4433b5168c605e3e2be
humanoid.xml 85816f372c826d2094b4a598918233bd9c5843b2439119eece2733bdc2e0d073
inverted_double_pendulum.xml 2b4eadf03bd79a8772abd4c1a626b5755747f841801a694ea9528cc49211ba46
inverted_pendulum.xml 80910a9af85cd47072be82d6f92c5e6a115d0eecc3eb464e58542b285c89fb7f"

sha() { sha256sum "$1" | cut -d' ' -f1; }
say() { printf 'setup: %s\n' "$*"; }
py=${PYTHON:-python3}
mkdir -p "$deps/wheels"

fetch_wheel() { # name version -> path of the wheel in .deps/wheels
  local name=$1 ver=$2 w
  w=$(ls "$deps/wheels/${name}-${ver}-"*.whl 2>/dev/null | head -1 || true)
  if [ -z "$w" ]; then
    say "downloading ${name}==${ver} from PyPI" >&2
    "$py" -m pip download -q --no-deps --only-binary=:all: "${name}==${ver}" -d "$deps/wheels" >&2
    w=$(ls "$deps/wheels/${name}-${ver}-"*.whl | head -1)
  fi
  echo "$w"
}

# 1. MuJoCo native library + headers
lib="$deps/mujoco/lib/libmujoco.so.$MUJOCO_VERSION"
if [ ! -f "$lib" ] || [ "$(sha "$lib")" != "$LIB_SHA" ]; then
  w=$(fetch_wheel mujoco "$MUJOCO_VERSION")
  tmp=$(mktemp -d)
  unzip -q -o "$w" "mujoco/libmujoco.so.$MUJOCO_VERSION" 'mujoco/include/*' -d "$tmp"
  got=$(sha "$tmp/mujoco/libmujoco.so.$MUJOCO_VERSION")
  if [ "$got" != "$LIB_SHA" ]; then
    echo "setup: libmujoco.so.$MUJOCO_VERSION from $w has sha256 $got, expected $LIB_SHA; delete $deps/wheels and retry" >&2
    rm -rf "$tmp"; exit 1
  fi
  rm -rf "$deps/mujoco"; mkdir -p "$deps/mujoco/lib"
  mv "$tmp/mujoco/libmujoco.so.$MUJOCO_VERSION" "$deps/mujoco/lib/"
  mv "$tmp/mujoco/include" "$deps/mujoco/include"
  rm -rf "$tmp"
fi
ln -sf "libmujoco.so.$MUJOCO_VERSION" "$deps/mujoco/lib/libmujoco.so"
say "MuJoCo $MUJOCO_VERSION: $deps/mujoco/lib (sha256 ok)"

# 2. Gymnasium MJCF assets
check_assets() {
  local bad=0 name want
  while read -r name want; do
    if [ ! -f "$deps/assets/$name" ] || [ "$(sha "$deps/assets/$name")" != "$want" ]; then bad=1; fi
  done <<<"$ASSETS"
  return $bad
}
if ! check_assets; then
  w=$(fetch_wheel gymnasium "$GYM_VERSION")
  tmp=$(mktemp -d)
  unzip -q -o "$w" 'gymnasium/envs/mujoco/assets/*.xml' -d "$tmp"
  mkdir -p "$deps/assets"
  while read -r name want; do
    f="$tmp/gymnasium/envs/mujoco/assets/$name"
    got=$(sha "$f")
    if [ "$got" != "$want" ]; then
      echo "setup: asset $name from $w has sha256 $got, expected $want" >&2; rm -rf "$tmp"; exit 1
    fi
    cp "$f" "$deps/assets/$name"
  done <<<"$ASSETS"
  rm -rf "$tmp"
fi
say "Gymnasium $GYM_VERSION assets: $deps/assets (sha256 ok)"

# 3. The Python reference venv (default; --no-venv skips it) and the parity fixtures
if [ "$want_venv" = 1 ]; then
  if [ ! -x "$deps/venv/bin/python" ]; then
    "$py" -m venv "$deps/venv"
  fi
  # gymnasium.envs.mujoco imports imageio and packaging (the [mujoco] extra), even without rendering.
  if ! "$deps/venv/bin/python" -c "import gymnasium, mujoco, tensorboard, gymnasium.envs.mujoco.mujoco_env; assert gymnasium.__version__=='$GYM_VERSION' and mujoco.__version__=='$MUJOCO_VERSION'" 2>/dev/null; then
    say "installing gymnasium[mujoco]==$GYM_VERSION mujoco==$MUJOCO_VERSION into $deps/venv"
    "$deps/venv/bin/python" -m pip install -q "gymnasium[mujoco]==$GYM_VERSION" "mujoco==$MUJOCO_VERSION" "numpy>=2,<3" "tensorboard==2.22.0"
  fi
  say "reference venv: $deps/venv"
  fixture="$deps/fixtures/gym_v5.bin.gz"
  if [ ! -f "$fixture" ] || [ tools/gen_reference.py -nt "$fixture" ]; then
    say "generating the Gymnasium parity fixtures ($fixture)"
    "$deps/venv/bin/python" tools/gen_reference.py --out "$fixture"
  fi
  say "parity fixtures: $fixture"
fi
# 4. Optional: software Vulkan (lavapipe) so the wgpu backend's GPU tests run without a GPU.
# Only as root with apt-get, and only when mesa-vulkan-drivers is missing; skipped quietly otherwise.
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
  && ! dpkg-query -W -f='${Status}' mesa-vulkan-drivers 2>/dev/null | grep -q 'install ok installed'; then
  say "installing mesa-vulkan-drivers (lavapipe software Vulkan for the GPU tests)"
  if DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers >/dev/null 2>&1 \
    || { apt-get update -qq >/dev/null 2>&1 \
         && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers >/dev/null 2>&1; }; then
    say "lavapipe: installed"
  else
    say "lavapipe: apt-get install mesa-vulkan-drivers failed; GPU tests will skip without an adapter"
  fi
fi

# 5. The Python bridge (with the venv): the pinned build/test packages of the Python reference
# checks (tests/python: maturin, pytest, JAX on CPU, MJX), then the asac_gpu extension module
# (tools/pybridge) built with maturin into the venv, only when its Rust sources changed
# (tools/pybridge/build.sh keeps the fingerprint in .deps/pybridge.stamp). ASAC_SB3=1 also
# installs Stable-Baselines3 (pulls torch, several GB) for the opt-in SB3 check.
if [ "$want_venv" = 1 ]; then
  BRIDGE_PINS="maturin==1.16.0 pytest==9.2.0 jax==0.10.2 jaxlib==0.10.2 mujoco-mjx==3.17.0 scipy==1.17.1 trimesh==5.2.4"
  [ "${ASAC_SB3:-0}" = 1 ] && BRIDGE_PINS="$BRIDGE_PINS stable-baselines3==2.9.2"
  pins_ok=1
  for p in $BRIDGE_PINS; do # name==version installed <=> its dist-info directory exists
    n=${p%%==*}
    ls -d "$deps"/venv/lib/python3*/site-packages/"${n//-/_}-${p##*==}.dist-info" >/dev/null 2>&1 || pins_ok=0
  done
  if [ "$pins_ok" = 0 ]; then
    say "installing $BRIDGE_PINS into $deps/venv"
    "$deps/venv/bin/python" -m pip install -q $BRIDGE_PINS
  fi
  tools/pybridge/build.sh
  say "Python bridge: asac_gpu in $deps/venv (checks: $deps/venv/bin/python -m pytest tests/python -q)"
fi
say "done"
