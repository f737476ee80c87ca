#!/usr/bin/env bash
# Creates the project's Python environment `.venv` with the reference packages the tests
# compare against (crafter 1.8.3). Idempotent: does nothing when it is already complete.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
if .venv/bin/python -c "import crafter, numpy" >/dev/null 2>&1; then
    echo "setup-python: .venv has crafter; nothing to install."
    exit 0
fi
if ! command -v "$PY" >/dev/null 2>&1; then
    echo "setup-python: $PY not found; install Python 3.9+ (the Crafter reference tests need it)." >&2
    exit 1
fi
echo "setup-python: creating .venv with crafter==1.8.3 (reference for the Crafter tests)."
if ! "$PY" -m venv .venv 2>/dev/null; then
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
.venv/bin/python -m pip install --quiet --disable-pip-version-check "crafter==1.8.3"
.venv/bin/python -c "import crafter" && echo "setup-python: done."
