#!/usr/bin/env bash
# The README's quick start: train EMERALD on Crafter with the default preset (`auto`: paper on
# a discrete GPU, small on anything else). Installs lavapipe first when no Vulkan driver is
# present (Debian/Ubuntu, idempotent), builds the release binary, then runs
# `emerald-wgpu train` with any arguments given here (e.g. --steps 200000, --run-dir DIR,
# --resume). Crafter's textures are found or fetched by the binary itself.
set -euo pipefail
cd "$(dirname "$0")/.."

tools/install-lavapipe.sh
echo "== cargo build --release"
cargo build --release --quiet
exec target/release/emerald-wgpu train "$@"
