#!/bin/sh
# Creates (when absent) and brings up the project's eight virtual CAN buses vcan0..vcan7
# (docs/CONVENTIONS.md: can0..can7 on the robot) with txqueuelen 1000, using iproute2's `ip`
# (busybox's `ip` has no `type vcan`). All changes go through one `ip -batch` process: every exec
# costs a lot under TCG emulation.
# Needs root or CAP_NET_ADMIN unless every interface already exists, is up and has txqueuelen 1000.
# Usage: setup-vcan.sh [count]   (default 8)
set -eu
count=${1:-8}
IFF_UP=1
batch=""
i=0
while [ "$i" -lt "$count" ]; do
    dev="vcan$i"
    if [ ! -e "/sys/class/net/$dev" ]; then
        batch="${batch}link add dev $dev txqueuelen 1000 type vcan
link set dev $dev up
"
    else
        read -r qlen < "/sys/class/net/$dev/tx_queue_len"
        read -r flags < "/sys/class/net/$dev/flags"
        if [ "$qlen" != 1000 ] || [ $((flags & IFF_UP)) = 0 ]; then
            batch="${batch}link set dev $dev down
link set dev $dev txqueuelen 1000
link set dev $dev up
"
        fi
    fi
    i=$((i + 1))
done
if [ -n "$batch" ]; then
    printf '%s' "$batch" | ip -batch -
fi
i=0
while [ "$i" -lt "$count" ]; do
    dev="vcan$i"
    read -r qlen < "/sys/class/net/$dev/tx_queue_len"
    read -r mtu < "/sys/class/net/$dev/mtu"
    read -r flags < "/sys/class/net/$dev/flags"
    if [ "$qlen" != 1000 ] || [ $((flags & IFF_UP)) = 0 ]; then
        echo "setup-vcan: $dev is not up with txqueuelen 1000 (txqueuelen $qlen, flags $flags)" >&2
        exit 1
    fi
    echo "setup-vcan: $dev up, txqueuelen $qlen, mtu $mtu"
    i=$((i + 1))
done
