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
"$(dirname "$0")/apt-install.sh" install-lavapipe \
    "Install your distribution's Mesa Vulkan drivers (lavapipe) and Vulkan loader by hand, e.g. 'dnf install mesa-vulkan-drivers vulkan-loader'." \
    mesa-vulkan-drivers libvulkan1
if have_loader && have_driver; then
    echo "install-lavapipe: installed."
else
    echo "install-lavapipe: installation finished but no Vulkan driver manifest was found." >&2
    exit 1
fi
