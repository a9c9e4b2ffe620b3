#!/usr/bin/env bash
# Bring up a virtual SocketCAN interface (vcan0) for the socketcan-marked tests. Best effort:
# exits 0 with a message when the kernel cannot provide vcan (containers, WSL1, macOS), so CI
# runs the rest and the SocketCAN tests skip with their reason.
#
#   sudo tools/setup_vcan.sh [IFNAME]      (default vcan0)
set -u
IF="${1:-vcan0}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

if ip link show "$IF" >/dev/null 2>&1; then
    $SUDO ip link set up "$IF" && echo "setup_vcan: $IF already present, up" && exit 0
fi
if ! $SUDO modprobe vcan 2>/dev/null; then
    echo "setup_vcan: vcan module missing; trying linux-modules-extra-$(uname -r)"
    if command -v apt-get >/dev/null 2>&1; then
        $SUDO apt-get update -qq >/dev/null 2>&1 || true
        $SUDO apt-get install -y -qq "linux-modules-extra-$(uname -r)" >/dev/null 2>&1 || true
    fi
    if ! $SUDO modprobe vcan 2>/dev/null; then
        echo "setup_vcan: cannot load the vcan module here; SocketCAN tests will skip"
        exit 0
    fi
fi
if ! $SUDO ip link add dev "$IF" type vcan 2>/dev/null; then
    ip link show "$IF" >/dev/null 2>&1 || { echo "setup_vcan: cannot create $IF"; exit 0; }
fi
$SUDO ip link set up "$IF" || { echo "setup_vcan: cannot bring $IF up"; exit 0; }
echo "setup_vcan: $IF is up"
ip -details link show "$IF" || true
