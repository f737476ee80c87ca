#!/usr/bin/env bash
# Installs Xvfb, the virtual X server `play`'s tests open their window on (issue 26).
# Idempotent: does nothing (and says so) when Xvfb is already on the PATH.
set -euo pipefail

if command -v Xvfb >/dev/null 2>&1; then
    echo "install-xvfb: Xvfb is present; nothing to install."
    exit 0
fi

echo "install-xvfb: Xvfb not found; installing it (xvfb)."
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install-xvfb: apt-get not found. Install your distribution's Xvfb by hand," >&2
    echo "  e.g. 'dnf install xorg-x11-server-Xvfb'." >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        echo "install-xvfb: need root to run: apt-get install -y xvfb" >&2
        exit 1
    fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq xvfb >/dev/null
if command -v Xvfb >/dev/null 2>&1; then
    echo "install-xvfb: installed."
else
    echo "install-xvfb: installation finished but Xvfb is not on the PATH." >&2
    exit 1
fi
