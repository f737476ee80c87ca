#!/usr/bin/env bash
# Extracts Debian 12's own lavapipe (Mesa 22.3.6, what this project ran on before issue 43)
# beside the project, without installing it, so that an old binary and a new one can be
# measured on both drivers in the same run:
#   tools/baseline-lavapipe.sh            # extracts once into .baseline/mesa-22/, prints the manifest
#   VK_ICD_FILENAMES="$(tools/baseline-lavapipe.sh --icd)" target/release/emerald-wgpu info
# The manifest names the extracted library by its absolute path, so the Vulkan loader takes
# that driver instead of the installed one. Idempotent. Needs apt-get (no root: `apt-get
# download` fetches into the current folder) and a Debian 12 package index.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD/.baseline/mesa-22"
icd="$root/lvp_icd.json"
suite="${EMERALD_BASELINE_SUITE:-bookworm}"

if [ ! -e "$icd" ]; then
    if ! command -v apt-get >/dev/null 2>&1 || ! command -v dpkg-deb >/dev/null 2>&1; then
        echo "baseline-lavapipe: needs apt-get and dpkg-deb (Debian or Ubuntu)." >&2
        exit 1
    fi
    mkdir -p "$root/pkg"
    (cd "$root/pkg" && apt-get download -q "mesa-vulkan-drivers/$suite" 2>&1 | grep -v "unsandboxed" >&2 || true; ls mesa-vulkan-drivers_*.deb >/dev/null 2>&1) || {
        echo "baseline-lavapipe: 'apt-get download mesa-vulkan-drivers/$suite' failed:" \
            "run 'apt-get update' (as root), or set EMERALD_BASELINE_SUITE to a suite in the index." >&2
        exit 1
    }
    deb="$(ls "$root"/pkg/mesa-vulkan-drivers_*.deb | awk 'NR == 1')"
    dpkg-deb -x "$deb" "$root/fs"
    lib="$(find "$root/fs" -name libvulkan_lvp.so | awk 'NR == 1')"
    if [ -z "$lib" ]; then
        echo "baseline-lavapipe: $deb has no libvulkan_lvp.so." >&2
        exit 1
    fi
    # The package's own manifest, its library named by absolute path.
    manifest="$(find "$root/fs" -name 'lvp_icd*.json' | awk 'NR == 1')"
    sed -E "s|\"library_path\": *\"[^\"]*\"|\"library_path\": \"$lib\"|" "$manifest" >"$icd"
    echo "baseline-lavapipe: extracted $(basename "$deb") into $root" >&2
fi
if [ "${1:-}" = "--icd" ]; then
    echo "$icd"
else
    echo "baseline-lavapipe: VK_ICD_FILENAMES=$icd selects it" >&2
    echo "$icd"
fi
