#!/usr/bin/env bash
# The project's test command (README, .ci/run): format and lint checks, then every unit,
# kernel and environment test in release mode: kernels on the best adapter here (lavapipe on
# a machine without a GPU, installed on first use), every kernel translated for Metal, DX12
# and GL with naga and its SPIR-V checked by spirv-val (installed on first use), the Crafter
# port against the Python package in the project's `.venv` (made on first use).
set -euo pipefail
cd "$(dirname "$0")/.."

tools/install-lavapipe.sh
tools/install-spirv-tools.sh
# play's window tests need a virtual X server; without one they skip (and fail under CI=true).
tools/install-xvfb.sh || echo "test.sh: no Xvfb: play's window tests will say SKIPPED (fail under CI=true)"
tools/setup-python.sh
# Tests and CI select kernel variants by rule, never by timing: the same kernels, so the
# same arithmetic, on every machine (a user's run tunes once per adapter and caches it).
export EMERALD_TUNE="${EMERALD_TUNE:-off}"

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --release --all-targets --quiet -- -D warnings
echo "== cargo test --release"
# Kernel tests each open the device; two test binaries at a time suit two cores.
cargo test --release -- --test-threads=2
