#!/usr/bin/env bash
# Installs (or upgrades to) the newest lavapipe, Mesa's CPU Vulkan driver, that the system's
# package manager can give, at least Mesa 24: Mesa 25 ran the `learn` update 1.4-2x faster
# than Debian 12's own Mesa 22.3.6 (README, "The CPU driver").
#   - Debian 12 (bookworm): from the `bookworm-backports` suite, added as its own sources file
#     and pinned so that only Mesa's Vulkan driver and the libdrm it needs come from it.
#   - newer Debian and Ubuntu: their own Mesa.
# Idempotent: with Mesa >= 24's lavapipe and a Vulkan loader already there it says so and
# changes nothing. A Vulkan driver that is not Debian's Mesa package (a GPU vendor's, or one
# installed by hand) is left alone.
# EMERALD_LAVAPIPE_MIN_MAJOR (default 24) sets the oldest Mesa accepted.
set -euo pipefail

min_major="${EMERALD_LAVAPIPE_MIN_MAJOR:-24}"
sources_file=/etc/apt/sources.list.d/emerald-bookworm-backports.sources
pin_file=/etc/apt/preferences.d/emerald-lavapipe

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
# The installed mesa-vulkan-drivers version ("25.0.7-2~bpo12+1"), empty when not installed.
mesa_version() {
    { dpkg-query -W -f='${db:Status-Status} ${Version}\n' mesa-vulkan-drivers 2>/dev/null || true; } |
        awk '$1 == "installed" { print $2 }'
}
mesa_major() { mesa_version | sed -E 's/^([0-9]+:)?([0-9]+).*/\2/'; }
say() { echo "install-lavapipe: $*"; }

if ! command -v dpkg-query >/dev/null 2>&1 || ! command -v apt-get >/dev/null 2>&1; then
    if have_loader && have_driver; then
        say "a Vulkan loader and driver are present (no apt here to check lavapipe's version;"
        say "'emerald-wgpu info' prints the driver and says when it is older than Mesa $min_major)."
        exit 0
    fi
    echo "install-lavapipe: apt-get not found. Install your distribution's Mesa Vulkan drivers" \
        "(lavapipe, Mesa >= $min_major) and Vulkan loader by hand, e.g." \
        "'dnf install mesa-vulkan-drivers vulkan-loader'." >&2
    exit 1
fi

current="$(mesa_version)"
if [ -z "$current" ] && have_loader && have_driver; then
    say "a Vulkan loader and a driver not from Mesa's package are present; nothing to install."
    exit 0
fi
if [ -n "$current" ] && [ "$(mesa_major)" -ge "$min_major" ] && have_loader; then
    say "lavapipe from Mesa $current is installed (>= $min_major); nothing to install."
    exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        echo "install-lavapipe: need root to install Mesa >= $min_major's lavapipe" \
            "(mesa-vulkan-drivers, libvulkan1); run this script as root or with sudo." >&2
        exit 1
    fi
fi

# shellcheck disable=SC1091
. /etc/os-release
codename="${VERSION_CODENAME:-}"

# The archive address that serves `bookworm` here, read from the system's own sources (a
# mirror stays a mirror), in deb822 files or one-line lists.
bookworm_uri() {
    local f
    for f in /etc/apt/sources.list.d/*.sources; do
        [ -e "$f" ] || continue
        [ "$f" = "$sources_file" ] && continue
        awk 'BEGIN { RS = ""; FS = "\n" }
            {
                uri = ""; ok = 0; deb = 0
                for (i = 1; i <= NF; i++) {
                    if ($i ~ /^URIs:/) { sub(/^URIs:[ \t]*/, "", $i); split($i, u, /[ \t]+/); uri = u[1] }
                    if ($i ~ /^Suites:/ && $i ~ /[ \t]bookworm([ \t]|$)/) ok = 1
                    if ($i ~ /^Types:/ && $i ~ /[ \t]deb([ \t]|$)/) deb = 1
                }
                if (ok && deb && uri != "") { print uri; exit }
            }' "$f"
    done
    { cat /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null || true; } |
        awk '$1 == "deb" { i = 2; if ($2 ~ /^\[/) { while ($i !~ /\]$/) i++; i++ }
                           if ($(i + 1) == "bookworm") { print $i } }'
}

export DEBIAN_FRONTEND=noninteractive
if [ "${ID:-}" = "debian" ] && [ "$codename" = "bookworm" ]; then
    uri="$(bookworm_uri | awk 'NR == 1')"
    if [ -z "$uri" ]; then
        echo "install-lavapipe: Debian 12 without a 'bookworm' entry in /etc/apt/sources.list(.d):" \
            "cannot tell which archive to add bookworm-backports from. Add the suite" \
            "bookworm-backports of your Debian mirror, then run this script again." >&2
        exit 1
    fi
    if [ ! -e "$sources_file" ]; then
        say "adding the bookworm-backports suite ($uri) as $sources_file"
        $SUDO tee "$sources_file" >/dev/null <<EOF
# Added by emerald-wgpu's tools/install-lavapipe.sh: Mesa >= 24's lavapipe for Debian 12.
# $pin_file lets only Mesa's Vulkan driver and the libdrm it needs come from here.
Types: deb
URIs: $uri
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
    fi
    if [ ! -e "$pin_file" ]; then
        say "pinning bookworm-backports to Mesa's Vulkan driver and libdrm ($pin_file)"
        $SUDO tee "$pin_file" >/dev/null <<'EOF'
# Added by emerald-wgpu's tools/install-lavapipe.sh. Nothing comes from bookworm-backports
# unless asked for (100, the suite's own default, under Debian 12's 500) but lavapipe
# (mesa-vulkan-drivers) and the libdrm it needs (>= 2.4.121); Mesa's GL driver, Xvfb and
# everything else stay Debian 12's own.
Package: *
Pin: release n=bookworm-backports
Pin-Priority: 100

Package: mesa-vulkan-drivers libdrm2 libdrm-common libdrm-amdgpu1 libdrm-intel1 libdrm-nouveau2 libdrm-radeon1
Pin: release n=bookworm-backports
Pin-Priority: 500
EOF
    fi
fi

if [ -n "$current" ]; then
    say "upgrading lavapipe from Mesa $current (older than $min_major, ~2x slower here)."
else
    say "no Vulkan driver found; installing lavapipe (mesa-vulkan-drivers, libvulkan1)."
fi
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null

now="$(mesa_version)"
if ! have_loader || ! have_driver || [ -z "$now" ]; then
    echo "install-lavapipe: installation finished but no Vulkan driver manifest was found." >&2
    exit 1
fi
if [ "$(mesa_major)" -lt "$min_major" ]; then
    # Still a working driver: warn, do not fail the caller (tools/test.sh, tools/train.sh).
    echo "install-lavapipe: warning: this system's packages give Mesa $now, older than" \
        "$min_major: lavapipe works but ~2x slower; a newer release of your distribution" \
        "(or its backports) has a newer Mesa." >&2
    exit 0
fi
say "installed lavapipe from Mesa $now."
