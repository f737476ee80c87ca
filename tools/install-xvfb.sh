#!/usr/bin/env bash
# Installs Xvfb, the virtual X server `play`'s tests open their window on (issue 26).
# Idempotent: does nothing (and says so) when Xvfb is already on the PATH.
set -euo pipefail

if command -v Xvfb >/dev/null 2>&1; then
    echo "install-xvfb: Xvfb is present; nothing to install."
    exit 0
fi

echo "install-xvfb: Xvfb not found; installing it (xvfb)."
"$(dirname "$0")/apt-install.sh" install-xvfb \
    "Install your distribution's Xvfb by hand, e.g. 'dnf install xorg-x11-server-Xvfb'." xvfb
if command -v Xvfb >/dev/null 2>&1; then
    echo "install-xvfb: installed."
else
    echo "install-xvfb: installation finished but Xvfb is not on the PATH." >&2
    exit 1
fi
