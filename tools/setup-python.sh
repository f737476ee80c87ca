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
"$PY" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check "crafter==1.8.3"
.venv/bin/python -c "import crafter" && echo "setup-python: done."
