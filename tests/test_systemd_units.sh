#!/bin/sh
# systemd/: the unit passes `systemd-analyze verify`, its `systemd-analyze security --offline=yes`
# exposure is at most 3.0, and the sysusers.d and tmpfiles.d entries apply cleanly to an empty root.
# Skips (77) where systemd-analyze is missing.
# usage: test_systemd_units.sh SOURCE_ROOT SLFMD_BINARY
set -eu
src=$1
bin=$2
command -v systemd-analyze >/dev/null 2>&1 || { echo "SKIP: systemd-analyze is not installed"; exit 77; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# verify checks that ExecStart exists: point it at the binary just built.
sed "s|/usr/sbin/slfmd|$bin|" "$src/systemd/slfmd.service" > "$tmp/slfmd.service"
cd "$tmp"
if ! systemd-analyze verify "$tmp/slfmd.service" > "$tmp/verify.log" 2>&1; then
    cat "$tmp/verify.log"
    echo "FAIL: systemd-analyze verify"
    exit 1
fi
if grep -v -e '^$' "$tmp/verify.log" | grep -q .; then
    cat "$tmp/verify.log"
    echo "FAIL: systemd-analyze verify printed warnings"
    exit 1
fi
systemd-analyze security --offline=yes "$tmp/slfmd.service" > "$tmp/security.log" 2>&1 || true
exposure=$(sed -n 's/.*Overall exposure level for slfmd.service: \([0-9.]*\).*/\1/p' "$tmp/security.log")
if [ -z "$exposure" ]; then
    cat "$tmp/security.log"
    echo "FAIL: no exposure level in the output of systemd-analyze security"
    exit 1
fi
echo "exposure: $exposure"
awk -v e="$exposure" 'BEGIN { exit !(e <= 3.0) }' || { cat "$tmp/security.log"; echo "FAIL: exposure $exposure > 3.0"; exit 1; }
# The settings the issue asks for, literally.
for want in 'Type=notify' 'WatchdogSec=' 'Restart=on-failure' 'ProtectSystem=strict' 'StateDirectory=slfmd' \
            'ConfigurationDirectory=slfmd' 'NoNewPrivileges=yes' 'DeviceAllow=char-usb_device' \
            'DeviceAllow=char-gpiochip' 'RestrictAddressFamilies='; do
    grep -q "^$want" "$src/systemd/slfmd.service" || { echo "FAIL: slfmd.service lacks $want"; exit 1; }
done
if grep -q '^PrivateDevices=yes' "$src/systemd/slfmd.service" || grep -q '^RestrictAddressFamilies=.*AF_PACKET' "$src/systemd/slfmd.service"; then
    echo "FAIL: PrivateDevices=yes or AF_PACKET in slfmd.service"
    exit 1
fi
# sysusers.d and tmpfiles.d into an empty root (nothing on the host is touched).
if command -v systemd-sysusers >/dev/null 2>&1 && command -v systemd-tmpfiles >/dev/null 2>&1; then
    mkdir -p "$tmp/root/etc"
    for f in passwd group shadow gshadow; do : > "$tmp/root/etc/$f"; done
    systemd-sysusers --root="$tmp/root" "$src/systemd/slfmd.sysusers"
    grep -q '^slfmd:' "$tmp/root/etc/passwd" || { echo "FAIL: sysusers created no slfmd user"; exit 1; }
    grep -q '^slfmd:' "$tmp/root/etc/group" || { echo "FAIL: sysusers created no slfmd group"; exit 1; }
    systemd-tmpfiles --root="$tmp/root" --create "$src/systemd/slfmd.tmpfiles"
    [ -d "$tmp/root/var/lib/slfmd/recordings" ] && [ -d "$tmp/root/etc/slfmd" ] || { echo "FAIL: tmpfiles"; exit 1; }
fi
# udev rules: group and mode on every rule, the galvo's VID:PID from proto/galvo-usb.md.
rules="$src/systemd/70-slfmd.rules"
grep -q 'ATTR{idVendor}=="1209", ATTR{idProduct}=="0001"' "$rules" || { echo "FAIL: galvo VID:PID"; exit 1; }
grep -q 'ef0500' "$rules" || { echo "FAIL: USB3 Vision rule"; exit 1; }
grep -q 'gpiochip' "$rules" || { echo "FAIL: gpiochip rule"; exit 1; }
if grep -v '^#' "$rules" | grep . | grep -v 'GROUP="slfmd", MODE="0660"' | grep -q .; then
    echo "FAIL: a udev rule without GROUP=slfmd MODE=0660"
    exit 1
fi
echo "ok"
