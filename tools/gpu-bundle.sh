#!/usr/bin/env bash
# Builds what `tools/gpu-check.sh` needs on a machine with nothing on it: the release binary,
# Crafter's textures and the check script itself, copied into DIR (under 60 MiB together).
#
#   tools/gpu-bundle.sh DIR        then, there:  DIR/gpu-check.sh OUTDIR
#
# DIR inside the repository should be ignored by git (e.g. `echo /gpu-bundle/ >>.git/info/exclude`)
# so that it travels with the working tree without being committed.
set -euo pipefail
[ $# -eq 1 ] || { echo "usage: $0 DIR" >&2; exit 2; }
DIR=$1
cd "$(dirname "$0")/.."
echo "gpu-bundle: building the release binary …"
cargo build --release --quiet --bin emerald-wgpu
mkdir -p "$DIR"
cp target/release/emerald-wgpu "$DIR/emerald-wgpu"
strip "$DIR/emerald-wgpu" 2>/dev/null || true
cp tools/gpu-check.sh "$DIR/gpu-check.sh"
# The binary's own search for the textures (CRAFTER_ASSETS, an installed crafter, the cache).
assets=$(target/release/emerald-wgpu crafter --steps 1 | sed -n 's/^textures: //p')
if [ -z "$assets" ] || [ ! -f "$assets/grass.png" ]; then
    echo "gpu-bundle: Crafter's textures were not found (see \`emerald-wgpu crafter --help\`)" >&2
    exit 1
fi
rm -rf "$DIR/crafter-assets"
cp -r "$assets" "$DIR/crafter-assets"
size=$(du -sm "$DIR" | cut -f1)
echo "gpu-bundle: $DIR holds emerald-wgpu, crafter-assets/ and gpu-check.sh: ${size} MiB"
if [ "$size" -ge 60 ]; then
    echo "gpu-bundle: over the 60 MiB a borrowed machine takes" >&2
    exit 1
fi
