#!/usr/bin/env bash
# Builds the Python extension module asac_gpu (tools/pybridge) into the reference venv with
# maturin, only when its sources changed since the last build (called by tools/setup.sh).
#
#   tools/pybridge/build.sh           build if stale (or if the module does not import)
#   tools/pybridge/build.sh --check   exit 1 (with a message) if stale, build nothing
#
# "Sources" are everything the compiled module is made of: this crate (Cargo.toml, Cargo.lock,
# build.rs, src/) and the main crate it depends on (Cargo.toml, Cargo.lock, build.rs, src/,
# shaders/). The Python half (python/asac_gpu/*.py) is installed editable and needs no rebuild.
# The fingerprint of the last build is kept in .deps/pybridge.stamp.
set -euo pipefail
top=$(cd "$(dirname "$0")/../.." && pwd)
cd "$top"
venv=.deps/venv
stamp=.deps/pybridge.stamp
log=.deps/pybridge-build.log

fingerprint() {
  {
    find Cargo.toml Cargo.lock build.rs src shaders \
      tools/pybridge/Cargo.toml tools/pybridge/Cargo.lock tools/pybridge/build.rs \
      tools/pybridge/pyproject.toml tools/pybridge/src -type f 2>/dev/null | LC_ALL=C sort | xargs sha256sum
    readlink -f "$venv/bin/python"
  } | sha256sum | cut -d' ' -f1
}

importable() {
  "$venv/bin/python" -c 'import asac_gpu._native' >/dev/null 2>&1
}

# Cheap stand-in for `importable` on the fast path: the built module and the editable install
# are where the last build put them.
installed() {
  ls tools/pybridge/python/asac_gpu/_native*.so >/dev/null 2>&1 \
    && ls -d "$venv"/lib/python*/site-packages/asac_gpu-*.dist-info >/dev/null 2>&1
}

if [ ! -x "$venv/bin/python" ]; then
  echo "pybridge: $venv is missing: run tools/setup.sh (without --no-venv)" >&2
  exit 1
fi
want=$(fingerprint)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && installed; then
  exit 0
fi
if [ "${1:-}" = "--check" ]; then
  echo "pybridge: the asac_gpu module in $venv is missing or older than its sources: run tools/setup.sh" >&2
  exit 1
fi
echo "pybridge: building the asac_gpu module (maturin develop --release; log: $log)" >&2
if ! VIRTUAL_ENV="$top/$venv" PATH="$top/$venv/bin:$PATH" \
  "$venv/bin/maturin" develop --release -m tools/pybridge/Cargo.toml >"$log" 2>&1; then
  tail -n 40 "$log" >&2
  echo "pybridge: the build failed (full log: $log)" >&2
  exit 1
fi
if ! importable; then
  tail -n 20 "$log" >&2
  echo "pybridge: built, but 'import asac_gpu._native' fails in $venv" >&2
  exit 1
fi
ldd "$(ls tools/pybridge/python/asac_gpu/_native*.so | head -1)" | grep -q "libmujoco.so.3.17.0 => $top/.deps/mujoco/lib/" || {
  echo "pybridge: warning: the module does not resolve libmujoco from $top/.deps/mujoco/lib (check its rpath)" >&2
}
echo "$want" >"$stamp"
