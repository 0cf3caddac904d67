#!/usr/bin/env bash
# Sets up weldcell on a fresh Debian 12 machine (as root) or reuses what is there:
#   1. the system libraries MuJoCo's headless renderer needs (OSMesa, EGL as fallback),
#   2. a virtual environment in .venv with the CPU build of torch pinned first,
#   3. the project itself, editable, with its test, benchmark and ecosystem-client extras.
# Safe to run again: each step is skipped when it is already done.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3.11}"
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3

need_apt=()
ldconfig -p 2>/dev/null | grep -q 'libOSMesa\.so' || need_apt+=(libosmesa6)
ldconfig -p 2>/dev/null | grep -q 'libEGL\.so' || need_apt+=(libegl1 libegl-mesa0)
if [ ${#need_apt[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "setup: installing ${need_apt[*]} (headless rendering)"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
    else
        echo "setup: warning: missing ${need_apt[*]}; install them (apt-get install ${need_apt[*]}) to render videos" >&2
    fi
fi

if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv with $("$PYTHON" --version)"
    "$PYTHON" -m venv .venv
fi
stamp=.venv/.weldcell-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    echo "setup: installing torch==2.13.0 (CPU) and weldcell into .venv"
    .venv/bin/python -m pip install -q --disable-pip-version-check "torch==2.13.0"
    # The constraint keeps torch at the CPU build whatever a client library (torchrl) asks for.
    echo "torch==2.13.0" > .venv/torch-constraint.txt
    .venv/bin/python -m pip install -q --disable-pip-version-check -c .venv/torch-constraint.txt -e ".[dev,bench,clients]"
    touch "$stamp"
fi
