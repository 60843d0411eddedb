#!/usr/bin/env bash
# Installs what cgdb_mj needs on a fresh machine (Python, pip and gcc are assumed):
#   - Mesa's EGL and OSMesa for MuJoCo's offscreen renderer (Debian/Ubuntu packages, when root);
#   - with the test extras, Chromium for the browser tests of the 3D pages (Debian's package, when root);
#   - a virtual environment .venv with the package and its pinned dependencies (+ extras given as $1).
# Idempotent: a second run with the same pyproject.toml does nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-}"

if ! ldconfig -p 2>/dev/null | grep -q libOSMesa || ! ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing Mesa EGL/OSMesa (apt-get)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglx-mesa0 libosmesa6 >/dev/null
  else
    echo "warning: Mesa EGL/OSMesa not found and cannot apt-get them; rendering will be unavailable" >&2
  fi
fi

# The tests open the 3D pages (cgdb_mj.view3d) in a real browser: Debian's headless Chromium.
if [[ ",$extras," == *",test,"* ]] && ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing Chromium for the browser tests (apt-get)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null
  else
    echo "warning: Chromium not found and cannot apt-get it; the browser tests will be skipped" >&2
  fi
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
stamp=".venv/.cgdb_mj-installed-$(cat pyproject.toml | sha256sum | cut -c1-16)${extras:+-$extras}"
if [ ! -f "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".${extras:+[$extras]}"
  touch "$stamp"
fi
