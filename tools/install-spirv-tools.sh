#!/usr/bin/env bash
# Installs spirv-val (Debian's spirv-tools), which the backend translation test runs on every
# SPIR-V module naga writes for our kernels. Idempotent: does nothing when it is on PATH.
set -euo pipefail

if command -v spirv-val >/dev/null 2>&1; then
    echo "install-spirv-tools: spirv-val is present; nothing to install."
    exit 0
fi
echo "install-spirv-tools: installing spirv-tools."
"$(dirname "$0")/apt-install.sh" install-spirv-tools \
    "Install SPIRV-Tools by hand (it provides spirv-val), e.g. 'dnf install spirv-tools' or 'brew install spirv-tools'." spirv-tools
command -v spirv-val >/dev/null 2>&1 || {
    echo "install-spirv-tools: spirv-tools installed but spirv-val is not on PATH" >&2
    exit 1
}
echo "install-spirv-tools: $(spirv-val --version | head -1)"
