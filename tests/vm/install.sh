#!/usr/bin/env bash
# Install what scripts/vcan-vm needs, if it is not there yet (idempotent; run as root):
#   Debian: linux-image-amd64 (the guest kernel, with vcan.ko), qemu-system-x86, can-utils
#           (candump in the guest), busybox-static (virtme-ng's initramfs), kmod, iproute2
#   PyPI:   virtme-ng (the vng command), in its own venv at $CANARM_VNG_VENV
#           (default /opt/canarm-virtme-ng), not in the system python.
# The kernel package's initramfs hook is skipped (INITRD=No): virtme-ng builds its own
# initramfs and only needs /boot/vmlinuz-* and /lib/modules/<version>.
set -uo pipefail

VNG_VERSION=1.42
VNG_VENV=${CANARM_VNG_VENV:-/opt/canarm-virtme-ng}
PKGS=(linux-image-amd64 qemu-system-x86 can-utils busybox-static kmod iproute2)

T0=$(date +%s)
say() { echo "vcan-vm install [$(( $(date +%s) - T0 ))s] $*"; }
die() { echo "vcan-vm install: FAILED: $*" >&2; exit 1; }

have_tools() {  # every file the VM tier uses
    compgen -G "/lib/modules/*/kernel/drivers/net/can/vcan.ko*" >/dev/null \
        && compgen -G "/boot/vmlinuz-*" >/dev/null \
        && command -v qemu-system-x86_64 >/dev/null && command -v candump >/dev/null \
        && command -v busybox >/dev/null && command -v ip >/dev/null \
        && { command -v modprobe >/dev/null || [ -x /usr/sbin/modprobe ] || [ -x /sbin/modprobe ]; }
}

missing=()
for p in "${PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ] && have_tools; then
    say "Debian packages present: ${PKGS[*]}"
else
    [ "$(id -u)" = 0 ] || die "need root to apt-get install ${missing[*]}"
    say "apt-get install ${missing[*]} (a few minutes) ..."
    export DEBIAN_FRONTEND=noninteractive INITRD=No
    apt-get update -q >/tmp/canarm-vcan-apt.log 2>&1 || die "apt-get update failed (see /tmp/canarm-vcan-apt.log)"
    if ! apt-get install -y -q --no-install-recommends \
            -o Dpkg::Options::=--force-confdef -o Dpkg::Options::=--force-confold \
            "${missing[@]}" >>/tmp/canarm-vcan-apt.log 2>&1; then
        # a kernel/initramfs/bootloader hook may fail in a container; the VM does not need them
        say "apt-get install reported an error (see /tmp/canarm-vcan-apt.log); checking the files the VM needs"
        dpkg --configure -a >>/tmp/canarm-vcan-apt.log 2>&1 || true
    fi
    have_tools || { tail -20 /tmp/canarm-vcan-apt.log >&2; die "the packages did not install the kernel, qemu, candump and busybox"; }
    say "Debian packages installed"
fi

if [ -x "$VNG_VENV/bin/vng" ] && [ "$("$VNG_VENV/bin/vng" --version 2>/dev/null)" = "virtme-ng $VNG_VERSION" ]; then
    say "virtme-ng $VNG_VERSION present in $VNG_VENV"
else
    PY=$(command -v python3) || die "no python3 to make the virtme-ng venv"
    say "pip install virtme-ng==$VNG_VERSION into $VNG_VENV ..."
    rm -rf "$VNG_VENV"
    "$PY" -m venv "$VNG_VENV" >/tmp/canarm-vcan-pip.log 2>&1 \
        && "$VNG_VENV/bin/pip" install -q --disable-pip-version-check "virtme-ng==$VNG_VERSION" >>/tmp/canarm-vcan-pip.log 2>&1 \
        || { tail -20 /tmp/canarm-vcan-pip.log >&2; die "could not install virtme-ng $VNG_VERSION with $PY"; }
    say "virtme-ng installed: $("$VNG_VENV/bin/vng" --version 2>/dev/null)"
fi
