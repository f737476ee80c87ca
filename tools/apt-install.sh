#!/usr/bin/env bash
# The Debian/Ubuntu install step the tools/install-*.sh scripts share: apt-get (through sudo
# when not root) installs PACKAGES quietly, or says what to run by hand.
# usage: tools/apt-install.sh NAME "HINT without apt-get" PACKAGE...
set -euo pipefail
name="$1"
hint="$2"
shift 2
if ! command -v apt-get >/dev/null 2>&1; then
    echo "$name: apt-get not found. $hint" >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        echo "$name: need root to run: apt-get install -y $*" >&2
        exit 1
    fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq "$@" >/dev/null
