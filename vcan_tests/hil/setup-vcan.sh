#!/bin/sh
# Creates (when absent) and brings up the project's eight virtual CAN buses vcan0..vcan7
# (docs/CONVENTIONS.md: can0..can7 on the robot) with txqueuelen 1000, using iproute2's `ip`.
# Needs root or CAP_NET_ADMIN unless every interface already exists, is up and has txqueuelen 1000.
# Usage: setup-vcan.sh [count]   (default 8)
set -eu
count=${1:-8}
i=0
while [ "$i" -lt "$count" ]; do
    dev="vcan$i"
    if ! ip link show dev "$dev" >/dev/null 2>&1; then
        ip link add dev "$dev" type vcan
    fi
    qlen=$(cat "/sys/class/net/$dev/tx_queue_len")
    state=$(cat "/sys/class/net/$dev/operstate")
    if [ "$qlen" != 1000 ] || [ "$state" = down ]; then
        ip link set dev "$dev" down
        ip link set dev "$dev" txqueuelen 1000
        ip link set dev "$dev" up
    fi
    mtu=$(cat "/sys/class/net/$dev/mtu")
    echo "setup-vcan: $dev up, txqueuelen $(cat "/sys/class/net/$dev/tx_queue_len"), mtu $mtu"
    i=$((i + 1))
done
