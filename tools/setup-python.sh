#!/usr/bin/env bash
# Creates the project's Python environment `.venv` with the packages of
# tools/python-requirements.txt: crafter 1.8.3 (the reference the Crafter port is tested
# against, and `--env crafter-py`), ale-py (Atari with its ROMs, `--env atari:GAME`) and
# numba (crafter's fast world generation). Idempotent: does nothing when it is complete.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
if .venv/bin/python -c "import crafter, ale_py, numba, numpy" >/dev/null 2>&1; then
    echo "setup-python: .venv has crafter, ale-py and numba; nothing to install."
    exit 0
fi
if ! command -v "$PY" >/dev/null 2>&1; then
    echo "setup-python: $PY not found; install Python 3.9+ (the Crafter reference tests need it)." >&2
    exit 1
fi
echo "setup-python: making .venv with $(grep -v '^#' tools/python-requirements.txt | tr '\n' ' ')"
if [ -x .venv/bin/python ]; then
    : # completing an existing venv
elif ! "$PY" -m venv .venv 2>/dev/null; then
    # Debian's system Python ships venv separately.
    if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" -eq 0 ]; then
        echo "setup-python: $PY has no venv module; installing python3-venv."
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
        rm -rf .venv
        "$PY" -m venv .venv
    else
        echo "setup-python: $PY cannot create a venv; install python3-venv (Debian/Ubuntu) and rerun." >&2
        exit 1
    fi
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tools/python-requirements.txt
.venv/bin/python -c "import crafter, ale_py, numba" && echo "setup-python: done."
