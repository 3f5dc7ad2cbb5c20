#!/bin/sh
# /init of the User-mode Linux HIL guest (scripts/hil.sh, CLAMPD_HIL_MODE=uml): the guest's root
# is the host's own root over hostfs (read-write), so the host's binaries, the test executables
# and this script run unchanged. Loads the CAN modules of Debian's user-mode-linux package, mounts
# proc, sys, a tmpfs on /dev/shm and /run (and on /tmp unless the job or the results live there),
# runs the job (guest-job.sh) and powers off. The job's exit status goes to <results>/guest-status
# (the host reads it; a UML guest has no exit-status device). Kernel command line:
#   clampd.job=<guest-job.sh> clampd.results=<dir> clampd.modules=<dir with the .ko files>
#   clampd.busybox=<static busybox, for insmod and poweroff>
#   clampd.guest=<k> (optional: one of several guests run at once; the status goes to
#   <results>/guest-status-<k> and the job sees CLAMPD_HIL_GUEST=k)
# Status 120: a module did not load; 121: the command line lacks a clampd.* word.
PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export PATH
mount -t proc proc /proc
mount -t sysfs sysfs /sys

say() { echo "clampd-hil-guest: $*"; }

job="" results="" modules="" busybox="" guest=""
for word in $(cat /proc/cmdline); do
    case "$word" in
        clampd.job=*) job=${word#clampd.job=} ;;
        clampd.results=*) results=${word#clampd.results=} ;;
        clampd.modules=*) modules=${word#clampd.modules=} ;;
        clampd.busybox=*) busybox=${word#clampd.busybox=} ;;
        clampd.guest=*) guest=${word#clampd.guest=} ;;
    esac
done

finish() {
    status=$1
    say "exit status $status"
    [ -n "$results" ] && echo "$status" > "$results/guest-status${guest:+-$guest}"
    sync
    "$busybox" poweroff -f
    exit "$status"
}

if [ -z "$job" ] || [ -z "$results" ] || [ -z "$modules" ] || [ -z "$busybox" ]; then
    say "kernel command line lacks clampd.job=, clampd.results=, clampd.modules= or clampd.busybox="
    finish 121
fi
# Load order: can, can-raw, can-bcm (python-can's periodic send), can-dev, vcan (no modules.dep: by path).
for m in can.ko can-raw.ko can-bcm.ko can-dev.ko vcan.ko; do
    if ! "$busybox" insmod "$modules/$m"; then
        say "insmod $m failed"
        finish 120
    fi
done
mount -t tmpfs -o mode=1777 tmpfs /dev/shm
mount -t tmpfs -o mode=755 tmpfs /run
case "$job$results" in
    */tmp/*) ;;
    *) mount -t tmpfs -o mode=1777 tmpfs /tmp ;;
esac
CLAMPD_HIL_PATH=uml
export CLAMPD_HIL_PATH
if [ -n "$guest" ]; then
    CLAMPD_HIL_GUEST=$guest
    export CLAMPD_HIL_GUEST
fi
say "modules loaded, running $job"
/bin/sh "$job" "$results"
finish $?
