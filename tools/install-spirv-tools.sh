#!/usr/bin/env bash
# Installs spirv-val (Debian's spirv-tools), which the backend translation test runs on every
# SPIR-V module naga writes for our kernels. Idempotent: does nothing when it is on PATH.
set -euo pipefail

if command -v spirv-val >/dev/null 2>&1; then
    echo "install-spirv-tools: spirv-val is present; nothing to install."
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install-spirv-tools: apt-get not found. Install SPIRV-Tools by hand (it provides" >&2
    echo "  spirv-val), e.g. 'dnf install spirv-tools' or 'brew install spirv-tools'." >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        echo "install-spirv-tools: need root to run: apt-get install -y spirv-tools" >&2
        exit 1
    fi
fi
echo "install-spirv-tools: installing spirv-tools."
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq spirv-tools >/dev/null
command -v spirv-val >/dev/null 2>&1 || {
    echo "install-spirv-tools: spirv-tools installed but spirv-val is not on PATH" >&2
    exit 1
}
echo "install-spirv-tools: $(spirv-val --version | head -1)"
