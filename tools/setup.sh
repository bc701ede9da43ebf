#!/bin/sh
# Installs every Debian package slfm needs (the list is tools/apt-packages.txt) and configures the
# build directory. Idempotent: safe to run again. Needs root on Debian 12.
set -eu
here=$(cd "$(dirname "$0")/.." && pwd)
packages=$(grep -v '^[[:space:]]*#' "$here/tools/apt-packages.txt" | tr '\n' ' ')
missing=""
for p in $packages; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get -o DPkg::Lock::Timeout=600 update -q
    # shellcheck disable=SC2086
    apt-get -o DPkg::Lock::Timeout=600 install -y --no-install-recommends $missing
fi
build=${1:-build}
if [ ! -f "$here/$build/build.ninja" ]; then
    meson setup "$here/$build" "$here"
fi
ninja -C "$here/$build"
