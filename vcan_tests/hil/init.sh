#!/bin/sh
# /init of the clampd HIL guest (busybox initramfs built by scripts/hil.sh).
#
# 1. loads the CAN and 9p modules of Debian's kernel by path, in dependency order (/modules/order),
# 2. mounts the host's root file system read-only over 9p (tag "host") on /host and the writable
#    results export (tag "results") on the same absolute path inside it,
# 3. chroots into the host root and runs the job named on the kernel command line
#    (clampd.job=<script> clampd.results=<dir>), which creates vcan0..vcan7 and runs the tests,
# 4. hands the job's exit status back: <results>/guest-status, and the isa-debug-exit port
#    (QEMU then exits with status 2*s+1), then powers off.
/bin/busybox --install -s /bin
export PATH=/bin

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
exec </dev/console >/dev/console 2>&1

say() { echo "clampd-hil-guest: $*"; }

# exit_with STATUS: report STATUS through isa-debug-exit (iobase 0xf4 = 244) and power off.
exit_with() {
    status=$1
    sync
    say "exit status $status"
    # One byte, written in octal so busybox printf accepts it.
    printf "\\$(printf '%03o' "$status")" | dd of=/dev/port bs=1 seek=244 count=1 2>/dev/null
    # Only reached when the device is absent.
    poweroff -f
}

while read -r module; do
    [ -n "$module" ] || continue
    if ! insmod "/modules/$module"; then
        say "insmod $module failed"
        exit_with 120
    fi
done < /modules/order

job=""
results=""
for word in $(cat /proc/cmdline); do
    case "$word" in
        clampd.job=*) job=${word#clampd.job=} ;;
        clampd.results=*) results=${word#clampd.results=} ;;
    esac
done
if [ -z "$job" ] || [ -z "$results" ]; then
    say "kernel command line lacks clampd.job= or clampd.results="
    exit_with 121
fi

mkdir -p /host
if ! mount -t 9p -o trans=virtio,version=9p2000.L,ro,msize=262144,cache=loose host /host; then
    say "cannot mount the host root over 9p"
    exit_with 122
fi
mount -t proc proc /host/proc
mount -t sysfs sysfs /host/sys
mount -t devtmpfs devtmpfs /host/dev
mkdir -p /dev/pts 2>/dev/null
mount -t devpts devpts /host/dev/pts 2>/dev/null
# A writable /tmp for the tests. The checkout (and so the job and the results folder) may itself live
# under /tmp (CI clones do): keep those trees visible by binding them back over the fresh tmpfs.
keep=""
for p in "$job" "$results"; do
    case "$p" in
        /tmp/?*) top=/tmp/$(echo "${p#/tmp/}" | cut -d/ -f1); case " $keep " in *" $top "*) ;; *) keep="$keep $top" ;; esac ;;
    esac
done
if [ -n "$keep" ]; then
    mkdir -p /keep-tmp
    mount -o bind /host/tmp /keep-tmp
fi
mount -t tmpfs -o mode=1777 tmpfs /host/tmp
for top in $keep; do
    mkdir -p "/host$top"
    if ! mount -o bind "/keep-tmp${top#/tmp}" "/host$top"; then
        say "cannot keep $top visible over the guest's /tmp"
        exit_with 123
    fi
done
mount -t tmpfs tmpfs /host/run 2>/dev/null
if ! mount -t 9p -o trans=virtio,version=9p2000.L,rw,msize=262144 results "/host$results"; then
    say "cannot mount the results export on $results"
    exit_with 123
fi

say "modules loaded, host root mounted, running $job"
chroot /host /bin/sh "$job" "$results"
status=$?
echo "$status" > "/host$results/guest-status"
umount "/host$results"
exit_with "$status"
