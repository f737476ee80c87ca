#!/usr/bin/env bash
# Installs lavapipe, Mesa's CPU Vulkan driver, when no Vulkan driver is present.
# Idempotent: does nothing (and says so) when a loader and a driver manifest already exist.
set -euo pipefail

# No `grep -q`: it exits at the first match, ldconfig then dies of SIGPIPE and `pipefail`
# reports the pipeline as failed (the check said "no driver" on machines that have one).
have_loader() { ldconfig -p 2>/dev/null | grep 'libvulkan\.so\.1' >/dev/null; }
have_driver() {
    local d
    for d in /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/share/vulkan/icd.d; do
        compgen -G "$d/*.json" >/dev/null 2>&1 && return 0
    done
    return 1
}

if have_loader && have_driver; then
    echo "install-lavapipe: a Vulkan loader and driver are present; nothing to install."
    exit 0
fi

echo "install-lavapipe: no Vulkan driver found; installing lavapipe (mesa-vulkan-drivers, libvulkan1)."
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install-lavapipe: apt-get not found. Install your distribution's Mesa Vulkan drivers" >&2
    echo "  (lavapipe) and Vulkan loader by hand, e.g. 'dnf install mesa-vulkan-drivers vulkan-loader'." >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        echo "install-lavapipe: need root to run: apt-get install -y mesa-vulkan-drivers libvulkan1" >&2
        exit 1
    fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
if have_loader && have_driver; then
    echo "install-lavapipe: installed."
else
    echo "install-lavapipe: installation finished but no Vulkan driver manifest was found." >&2
    exit 1
fi
