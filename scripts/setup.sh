#!/usr/bin/env bash
# Sets up a fresh machine for structvpr; safe to run again (does only what is missing).
#   - Debian packages for offscreen rendering through EGL on Mesa (several times faster than OSMesa)
#   - a virtual environment in .venv with the project installed in editable mode
# `setup.sh test` also installs the test extra (pytest, Ray, evo, ...); `make demo` needs none of it.
set -euo pipefail
cd "$(dirname "$0")/.."
EXTRA=""
[ "${1:-}" = "test" ] && EXTRA="[test]"

APT_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libopengl0)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PYTHON --version)"
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.structvpr-installed${EXTRA:+-test}
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing Python packages into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".${EXTRA}"
  touch "$stamp"
fi
echo "setup: ready (.venv/bin/structvpr)"
