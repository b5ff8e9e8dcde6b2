#!/usr/bin/env bash
# Create or refresh the project's virtual environment and make llvm_ad_rgb usable.
#
#   scripts/bootstrap.sh [VENV]      (default VENV: .venv)
#
# * creates VENV with the first python3 >= 3.10 found (PYTHON=... overrides);
# * installs this package in editable mode with its test extra whenever
#   pyproject.toml is newer than the last install (stamp file VENV/.pwt-installed);
# * looks for libLLVM >= 16 (Dr.Jit's LLVM backend needs it). If none is found and
#   we are root with apt-get, installs libllvm19; otherwise prints the command to
#   run and carries on: the tools then fall back to the scalar_rgb variant.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${1:-.venv}
PY=${PYTHON:-python3}

if ! "$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else 1)' 2>/dev/null; then
    echo "bootstrap: $PY is missing or older than Python 3.10; set PYTHON=/path/to/python3.10+" >&2
    exit 1
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "bootstrap: creating virtual environment $VENV"
    "$PY" -m venv "$VENV"
fi

stamp="$VENV/.pwt-installed"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    echo "bootstrap: installing pwt-mitsuba and its dependencies into $VENV"
    "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
    "$VENV/bin/python" -m pip install -q -e ".[test]"
    touch "$stamp"
fi

have_llvm() {
    if [ -n "${DRJIT_LIBLLVM_PATH:-}" ] && [ -f "$DRJIT_LIBLLVM_PATH" ]; then return 0; fi
    ldconfig -p 2>/dev/null | grep -Eq 'libLLVM(-|\.so\.)(1[6-9]|[2-9][0-9])' && return 0
    ls /usr/lib/llvm-1[6-9]/lib/libLLVM*.so* /usr/lib/llvm-[2-9][0-9]/lib/libLLVM*.so* >/dev/null 2>&1
}

if ! have_llvm; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "bootstrap: no libLLVM >= 16 found; installing libllvm19 (needed by llvm_ad_rgb)"
        if ! DEBIAN_FRONTEND=noninteractive apt-get install -y -q libllvm19 >/dev/null 2>&1; then
            apt-get update -q >/dev/null 2>&1 || true
            DEBIAN_FRONTEND=noninteractive apt-get install -y -q libllvm19 >/dev/null 2>&1 \
                || echo "bootstrap: apt-get install libllvm19 failed; falling back to scalar_rgb" >&2
        fi
    else
        echo "bootstrap: no libLLVM >= 16 found, so llvm_ad_rgb is unavailable and the tools fall" >&2
        echo "bootstrap: back to scalar_rgb (slow). To fix, run:  sudo apt-get install -y libllvm19" >&2
    fi
fi

"$VENV/bin/python" - <<'PY'
import drjit as dr
from pwt_mitsuba.variants import default_variant
print(f"bootstrap: ready (render variant {default_variant()}, "
      f"LLVM backend {'available' if dr.has_backend(dr.JitBackend.LLVM) else 'MISSING'})")
PY
