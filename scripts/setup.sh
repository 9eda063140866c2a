#!/usr/bin/env bash
# Sets up a fresh machine for structvpr; safe to run again (does only what is missing).
#   - Debian packages for offscreen rendering through EGL on Mesa (several times faster than OSMesa)
#   - a virtual environment in .venv with the project installed in editable mode, at the exact
#     versions of constraints/tested.txt (pyproject.toml has only lower bounds)
# `setup.sh test` also installs the test extra (pytest, Ray, evo, ...); `make demo` needs none of it.
# PYTHON picks the interpreter (default python3.11, else python3). TORCH_INDEX_URL, if set, is
# where torch comes from (https://download.pytorch.org/whl/cpu for a CPU build; PyPI's Linux
# torch is a CUDA build of several GB).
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
  # stock Debian and Ubuntu ship Python without its venv module (package python3-venv)
  if ! "$PYTHON" -m venv .venv 2>/dev/null; then
    rm -rf .venv
    if command -v apt-get >/dev/null; then
      ver=$("$PYTHON" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
      echo "setup: the venv module is missing; installing python${ver}-venv"
      SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
      $SUDO apt-get update -qq
      DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "python${ver}-venv" || \
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3-venv
      "$PYTHON" -m venv .venv
    else
      "$PYTHON" -m pip install -q --user virtualenv && "$PYTHON" -m virtualenv -q .venv
    fi
  fi
fi
stamp=.venv/.structvpr-installed${EXTRA:+-test}
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints/tested.txt -nt "$stamp" ]; then
  echo "setup: installing Python packages into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  if [ -n "${TORCH_INDEX_URL:-}" ]; then
    .venv/bin/python -m pip install -q -c constraints/tested.txt torch --index-url "$TORCH_INDEX_URL"
  fi
  .venv/bin/python -m pip install -q -c constraints/tested.txt -e ".${EXTRA}"
  touch "$stamp"
fi
echo "setup: ready (.venv/bin/structvpr)"
