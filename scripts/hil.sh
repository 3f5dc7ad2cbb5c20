#!/usr/bin/env bash
# The vcan hardware-in-the-loop (HIL) harness: runs the HIL tests over real SocketCAN on vcan0..vcan7.
#
# Usage: scripts/hil.sh [test-binary-or-command ...]
#   No arguments: builds the HIL test executables, clampd and clampd-emu in one cargo invocation (`cargo
#   build --profile test -p vcan_tests -p clampd --features vcan_tests/hil --test 'hil*' --bin clampd
#   --bin clampd-emu --message-format=json`) and runs each test executable with --test-threads=1.
#   Arguments: each argument is one command (a test executable, or a shell command such as
#   "candump -n 1 vcan0"); Rust test executables get --test-threads=1 appended.
#
# Path (a): the kernel has vcan (robot PC, laptop): creates vcan0..vcan7 natively and runs the tests.
# Path (b): it has not (this project's CI machines): boots a User-mode Linux guest (Debian's package
#   `user-mode-linux`, fetched with apt-get download and unpacked with dpkg-deb -x: no root needed at
#   run time, no KVM) whose root is the host's root over hostfs; it loads the CAN modules, creates
#   vcan0..vcan7 and runs the host's own executables natively (one CPU; each system call costs
#   ~30 us). Results come back in the results directory (the root is shared) and the console log.
# Path (c), CLAMPD_HIL_MODE=qemu: the same in a QEMU TCG guest with Debian's kernel, the host root
#   read-only over 9p (slower: every instruction emulated; kept as a fallback).
# None possible: fails and says what is missing. It never passes by skipping.
#
# Environment:
#   CLAMPD_HIL_MODE=auto|native|uml|qemu   (default auto: native when the kernel has vcan, else uml)
#   CLAMPD_HIL_UML_MEM=2048M           memory of each UML guest
#   CLAMPD_HIL_GUESTS=<n>              UML guests run at once, each taking the next command not yet
#                                      taken (default: 2 per host CPU, at most 4 and at most the
#                                      number of commands, when hil.sh builds the tests; 1 with arguments)
#   CLAMPD_HIL_PACE=0.02               `clampd run --pace` of the daemon tests (0.05 runs them 2.5x
#                                      faster in the UML guest, with more deadline misses: docs/hil.md)
#   CLAMPD_HIL_TEST_TIMEOUT=900        seconds per test command (a failure bound: hil_scenarios runs ~6.5 min)
#   CLAMPD_HIL_GUEST_TIMEOUT=1200      seconds for the whole guest run (boot + all tests; a failure bound)
#   CLAMPD_HIL_ACCEL=tcg               QEMU accelerator (KVM was seen hanging during boot here)
#   CLAMPD_HIL_KERNEL=<version>        e.g. 6.1.0-58-amd64 (default: what linux-image-amd64 depends on)
#   CLAMPD_HIL_MEM=1024 CLAMPD_HIL_SMP=2
set -euo pipefail

caller_cwd=$(pwd)
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
target=${CARGO_TARGET_DIR:-$repo/target}
case "$target" in /*) ;; *) target=$repo/$target ;; esac
hil=$target/hil
hil_src=$repo/vcan_tests/hil
mode=${CLAMPD_HIL_MODE:-auto}
test_timeout=${CLAMPD_HIL_TEST_TIMEOUT:-900}
guest_timeout=${CLAMPD_HIL_GUEST_TIMEOUT:-1200}
accel=${CLAMPD_HIL_ACCEL:-tcg}
mem=${CLAMPD_HIL_MEM:-1024}
smp=${CLAMPD_HIL_SMP:-2}
if [ "$accel" = kvm ]; then cpu=${CLAMPD_HIL_CPU:-host}; else cpu=${CLAMPD_HIL_CPU:-max}; fi
t_start=$(date +%s)

say() { echo "hil: $*" >&2; }
die() {
    echo "hil: FAILED: $*" >&2
    echo "HIL summary: FAILED: $*" >&2
    exit 1
}
elapsed() { echo $(($(date +%s) - t_start)); }
is_root() { [ "$(id -u)" = 0 ]; }

# Installs Debian packages when missing (root only). Arguments: pairs of command and package.
apt_updated=0
ensure_tools() {
    local missing_pkgs=() missing_cmds=()
    while [ $# -gt 0 ]; do
        local cmd=$1 pkg=$2
        shift 2
        if ! command -v "$cmd" >/dev/null 2>&1 && ! [ -x "$cmd" ]; then
            missing_pkgs+=("$pkg")
            missing_cmds+=("$cmd")
        fi
    done
    [ ${#missing_pkgs[@]} -eq 0 ] && return 0
    if ! is_root || ! command -v apt-get >/dev/null 2>&1; then
        die "missing ${missing_cmds[*]} (Debian packages: ${missing_pkgs[*]}); run as root on Debian to install them"
    fi
    say "installing ${missing_pkgs[*]}"
    apt_update
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${missing_pkgs[@]}" >&2 ||
        die "apt-get install ${missing_pkgs[*]} failed"
}
apt_update() {
    if [ "$apt_updated" = 0 ]; then
        apt-get update >&2 || die "apt-get update failed"
        apt_updated=1
    fi
}

# --- 1. what to run -----------------------------------------------------------------------------
commands=()
built=0
is_rust_test() { [[ "$1" =~ -[0-9a-f]{16}$ ]]; }
if [ $# -gt 0 ]; then
    for arg in "$@"; do
        first=${arg%% *}
        if is_rust_test "$first" && [[ "$arg" != *--test-threads* ]]; then
            arg="$arg --test-threads=1"
        fi
        commands+=("$arg")
    done
else
    built=1
    say "building the HIL test executables, clampd and clampd-emu"
    # One cargo invocation for all three: the test executables, and the real daemon and the
    # emulator they run (tests/hil_support/daemon.rs finds both next to the tests' deps/). With
    # the test profile (opt-level 1; `cargo test` uses it too) and one feature resolution, each
    # workspace crate is compiled once. Three invocations (`cargo test --no-run`, then `cargo
    # build --profile test` of each binary) resolved three feature sets and compiled the
    # workspace crates three times: with them cleaned (third-party crates built, load average
    # 3-4 on the 2-core machine) 319 s = 140 + 68 + 111 s, the one invocation 160 s.
    json=$(cargo build --profile test -p vcan_tests -p clampd --features vcan_tests/hil \
        --test 'hil*' --bin clampd --bin clampd-emu --message-format=json) ||
        die "cargo could not build the HIL tests, clampd and clampd-emu"
    # One JSON object a line; keep the executables of test targets named hil*.
    mapfile -t exes < <(printf '%s\n' "$json" |
        grep '"reason":"compiler-artifact"' |
        grep -E '"kind":\["test"\]' |
        grep -E '"name":"hil[^"]*"' |
        sed -n 's/.*"executable":"\([^"]*\)".*/\1/p')
    [ ${#exes[@]} -gt 0 ] || die "cargo built no HIL test executables (vcan_tests/tests/hil*.rs)"
    # One command a test (`--exact`), longest first by the durations measured in the guest
    # (target/hil/durations from this machine's last runs, else vcan_tests/hil/durations; a test
    # in neither goes first, as if long), so that guests run in parallel finish together.
    # (Only files that exist: awk stops at a missing one without reading the next.)
    known=()
    for f in "$hil/durations" "$hil_src/durations"; do
        [ -f "$f" ] && known+=("$f")
    done
    [ ${#known[@]} -gt 0 ] || known=(/dev/null)
    order=$(
        for exe in "${exes[@]}"; do
            bin=$(basename "$exe")
            bin=${bin%-*}
            names=$("$exe" --list --format terse 2>/dev/null | sed -n 's/: test$//p') ||
                die "$exe --list failed"
            [ -n "$names" ] || die "$exe lists no tests"
            for name in $names; do
                # This machine's own measurement first (target/hil/durations, written by the
                # last runs), then the repository's.
                secs=$(awk -v k="$bin::$name" '$1 == k && !done { print $2; done = 1 }' "${known[@]}")
                printf '%s\t%s\n' "${secs:-100000}" "$exe --exact $name --test-threads=1"
            done
        done | sort -t "$(printf '\t')" -k1,1 -g -r -s | cut -f2-
    ) || die "could not list the HIL tests"
    mapfile -t commands <<<"$order"
fi
say "${#commands[@]} command(s) to run"

# can-utils are used by the tests on both paths (candump, canplayer, cansend).
ensure_tools candump can-utils canplayer can-utils cansend can-utils log2asc can-utils ip iproute2 timeout coreutils

# Python CANopen node for the interop test: use an installed `canopen`, otherwise install it (with
# python-can) into target/hil/python, which the guest sees through the read-only host root too.
python=${CLAMPD_HIL_PYTHON:-$(command -v python3 || true)}
pydeps=$hil/python
if [ -z "$python" ]; then
    ensure_tools python3 python3
    python=$(command -v python3)
fi
python=$("$python" -c 'import sys; print(sys.executable)') || die "$python does not run"
if ! PYTHONPATH=$pydeps "$python" -c 'import canopen, can' 2>/dev/null; then
    if ! "$python" -m pip --version >/dev/null 2>&1; then
        if [ "$python" = /usr/bin/python3 ]; then
            ensure_tools /usr/lib/python3/dist-packages/pip python3-pip
        fi
        "$python" -m pip --version >/dev/null 2>&1 || die "$python has no pip to install canopen and python-can"
    fi
    say "installing canopen and python-can into $pydeps"
    mkdir -p "$pydeps"
    "$python" -m pip install --quiet --disable-pip-version-check --target "$pydeps" canopen python-can >&2 ||
        die "pip install canopen python-can failed (the CANopen interop tests need them)"
fi

mkdir -p "$hil/runs"
stamp=$(date -u +%Y%m%dT%H%M%SZ)-$$
run=$hil/runs/$stamp
mkdir -p "$run"
ln -sfn "$run" "$hil/last"
# Keep the five newest runs.
find "$hil/runs" -mindepth 1 -maxdepth 1 -type d | sort | head -n -5 | xargs -r rm -rf
printf '%s\n' "${commands[@]}" > "$run/commands"
{
    printf 'export CLAMPD_HIL_TEST_TIMEOUT=%q\n' "$test_timeout"
    printf 'export CLAMPD_HIL_PYTHON=%q\n' "$python"
    printf 'export PYTHONPATH=%q\n' "$pydeps${PYTHONPATH:+:$PYTHONPATH}"
    printf 'export CLAMPD_HIL_REPO=%q\n' "$repo"
    printf 'export CLAMPD_HIL_RESULTS=%q\n' "$run"
    printf 'export CLAMPD_HIL_CWD=%q\n' "$caller_cwd"
    printf 'export RUST_BACKTRACE=1\n'
} > "$run/env"

# --- 2. native vcan? -----------------------------------------------------------------------------
native_vcan() {
    # Every interface already there (a robot PC set up by its administrator)?
    local i ok=1
    for i in 0 1 2 3 4 5 6 7; do
        [ -e "/sys/class/net/vcan$i" ] || ok=0
    done
    [ "$ok" = 1 ] && return 0
    is_root || return 1
    command -v ip >/dev/null 2>&1 || return 1
    modprobe vcan 2>/dev/null || true
    if ip link add dev clampdprobe0 type vcan 2>/dev/null; then
        ip link delete dev clampdprobe0
        return 0
    fi
    return 1
}

# The daemon tests' pace (hil_support::daemon::pace), per path unless CLAMPD_HIL_PACE is set.
set_pace() {
    local p=${CLAMPD_HIL_PACE:-$1}
    printf 'export CLAMPD_HIL_PACE=%q\n' "$p" >> "$run/env"
    say "daemon tests at clampd run --pace $p"
}

run_native() {
    set_pace 0.02
    say "kernel has vcan: running natively"
    sh "$hil_src/setup-vcan.sh" 8 >&2 || die "could not set up vcan0..vcan7 (needs root or CAP_NET_ADMIN)"
    set +e
    (
        # shellcheck disable=SC1091
        . "$run/env"
        CLAMPD_HIL_PATH=native sh "$hil_src/run-tests.sh" "$run"
    )
    status=$?
    set -e
    echo "$status" > "$run/guest-status"
}

# --- 3. User-mode Linux guest --------------------------------------------------------------------
# Debian's user-mode-linux package: the kernel as a host program (linux.uml) and its modules.
# can-bcm: python-can's periodic send (the python CANopen node's heartbeat) uses the broadcast manager.
uml_modules=(net/can/can.ko net/can/can-raw.ko net/can/can-bcm.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko)

# Downloads user-mode-linux with apt-get download (cached in target/hil/uml-<version>) and keeps
# linux.uml and the CAN modules; sets $uml_dir.
fetch_uml() {
    local ver
    ver=$(apt-cache policy user-mode-linux 2>/dev/null | sed -n 's/^ *Candidate: *//p' | head -n1)
    if { [ -z "$ver" ] || [ "$ver" = "(none)" ]; } && is_root; then
        apt_update
        ver=$(apt-cache policy user-mode-linux 2>/dev/null | sed -n 's/^ *Candidate: *//p' | head -n1)
    fi
    if [ -z "$ver" ] || [ "$ver" = "(none)" ]; then
        # Offline: the newest cached one.
        ver=$(find "$hil" -maxdepth 1 -type d -name 'uml-*' -printf '%f\n' 2>/dev/null | sed 's/^uml-//' | sort -V | tail -n1)
    fi
    [ -n "$ver" ] || die "apt-cache knows no user-mode-linux package (Debian: apt-get update) and none is cached"
    uml_dir=$hil/uml-$ver
    if [ -x "$uml_dir/linux.uml" ] && [ -f "$uml_dir/complete" ]; then
        local have=1 m
        for m in "${uml_modules[@]}"; do
            [ -f "$uml_dir/modules/$(basename "$m")" ] || have=0
        done
        [ "$have" = 1 ] && return 0
    fi
    say "fetching Debian's user-mode-linux $ver (cached in $uml_dir)"
    local tmp
    tmp=$(mktemp -d "$hil/fetch.XXXXXX")
    (cd "$tmp" && apt-get download "user-mode-linux=$ver" >&2) || {
        rm -rf "$tmp"
        die "apt-get download user-mode-linux=$ver failed (network? apt-get update?)"
    }
    dpkg-deb -x "$tmp"/user-mode-linux_*.deb "$tmp/x" || die "cannot unpack user-mode-linux $ver"
    local kdir m
    kdir=$(find "$tmp/x/usr/lib/uml/modules" -mindepth 1 -maxdepth 1 -type d | head -n1)
    [ -x "$tmp/x/usr/bin/linux.uml" ] && [ -n "$kdir" ] || die "user-mode-linux $ver lacks linux.uml or its modules"
    rm -rf "$uml_dir"
    mkdir -p "$uml_dir/modules"
    mv "$tmp/x/usr/bin/linux.uml" "$uml_dir/"
    for m in "${uml_modules[@]}"; do
        [ -f "$kdir/kernel/$m" ] || die "user-mode-linux $ver lacks the module $m (CONFIG_CAN_VCAN)"
        mv "$kdir/kernel/$m" "$uml_dir/modules/"
    done
    rm -rf "$tmp"
    touch "$uml_dir/complete"
}

run_uml() {
    ensure_tools ip iproute2 dpkg-deb dpkg apt-get apt
    # A static busybox for insmod and poweroff (the host root has no kmod here).
    local busybox
    busybox=$(command -v busybox || true)
    if [ -z "$busybox" ] || ldd "$busybox" >/dev/null 2>&1; then
        if is_root; then
            say "installing busybox-static"
            apt_update
            DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends busybox-static >&2 ||
                die "apt-get install busybox-static failed"
            busybox=$(command -v busybox)
        else
            die "a static busybox is needed for the guest's insmod (Debian: busybox-static)"
        fi
    fi
    fetch_uml
    set_pace 0.02
    case "$repo$run" in *' '*) die "the repository path must not contain spaces (it goes on the kernel command line)" ;; esac
    # Several guests at once, each with its own kernel and its own eight buses (the tests inside
    # one guest share them, so they run one after another there); UML runs a guest on one host
    # CPU at a time.
    local guests=${CLAMPD_HIL_GUESTS:-}
    if [ -z "$guests" ]; then
        if [ "$built" = 1 ]; then
            # A guest at --pace 0.02 waits most of the time (two guests took 0.77 host CPUs
            # together): 2 per CPU, at most 4 (four on two CPUs ran each test as fast as one).
            guests=$(( $(nproc 2>/dev/null || echo 1) * 2 ))
            [ "$guests" -le 4 ] || guests=4
        else
            guests=1
        fi
    fi
    case "$guests" in '' | *[!0-9]* | 0) die "CLAMPD_HIL_GUESTS must be a positive number, not '$guests'" ;; esac
    [ "$guests" -le "${#commands[@]}" ] || guests=${#commands[@]}
    if [ "$guests" -gt 1 ]; then
        mkdir -p "$run/claims"
        printf 'export CLAMPD_HIL_CLAIMS=%q\n' "$run/claims" >> "$run/env"
    fi
    local t_boot k
    t_boot=$(date +%s)
    say "booting $guests User-mode Linux guest(s) ($(basename "$uml_dir")); console log(s): $run/serial*.log"
    for k in $(seq 1 "$guests"); do
        local word="" log=$run/serial.log tag=""
        if [ "$guests" -gt 1 ]; then
            word="clampd.guest=$k"
            log=$run/serial-$k.log
            tag="[guest $k] "
        fi
        rm -f "$run/guest-status${word:+-$k}" "$run/guest-exit${word:+-$k}"
        (
            set +e
            # The guest writes its console to stdout (con0=fd:0,fd:1); stdin from /dev/null.
            timeout --kill-after=10 "$guest_timeout" "$uml_dir/linux.uml" \
                "umid=clampd-hil-$stamp-$k" mem="${CLAMPD_HIL_UML_MEM:-2048M}" \
                root=/dev/root rootfstype=hostfs rootflags=/ rw \
                init="$hil_src/uml-init.sh" con=null con0=fd:0,fd:1 quiet \
                "clampd.job=$hil_src/guest-job.sh" "clampd.results=$run" \
                "clampd.modules=$uml_dir/modules" "clampd.busybox=$busybox" $word \
                </dev/null 2>&1 | tee "$log" | sed -u "s/^/$tag/" >&2
            echo "${PIPESTATUS[0]}" > "$run/guest-exit${word:+-$k}"
        ) &
    done
    wait
    say "guest(s) ran $(($(date +%s) - t_boot)) s"
    status=0
    for k in $(seq 1 "$guests"); do
        local sfx="" log=$run/serial.log qrc gst
        if [ "$guests" -gt 1 ]; then
            sfx=-$k
            log=$run/serial-$k.log
        fi
        qrc=$(cat "$run/guest-exit$sfx" 2>/dev/null || echo 1)
        if [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
            die "guest $k did not finish within ${guest_timeout}s (console log: $log)"
        fi
        [ -f "$run/guest-status$sfx" ] ||
            die "guest $k stopped without reporting a result (linux.uml exit $qrc; console log: $log)"
        gst=$(cat "$run/guest-status$sfx")
        case "$gst" in
            120) die "guest $k could not load a CAN module (console log: $log)" ;;
            121) die "guest $k's kernel command line lacks a clampd.* word" ;;
        esac
        [ "$gst" = 0 ] || status=$gst
    done
    if [ "$guests" -gt 1 ]; then
        merge_guests "$guests"
    fi
    return 0
}

# Merges the guests' status-<k> files into status (in command order) and writes the run's summary;
# a command that no guest finished (its guest died) is a failure.
merge_guests() {
    local guests=$1 n=0 passed=0 failed=0 timed_out=0 missing=0 cmd rc
    cat "$run"/status-* 2>/dev/null | sort -t '[' -k2,2 -n > "$run/status"
    while IFS= read -r cmd; do
        [ -n "$cmd" ] || continue
        n=$((n + 1))
        rc=$(cat "$run/rc-$n" 2>/dev/null || echo none)
        case "$rc" in
            0) passed=$((passed + 1)) ;;
            124 | 137) timed_out=$((timed_out + 1)) ;;
            none)
                missing=$((missing + 1))
                echo "HIL: [$n] NOT RUN (no guest finished it): $cmd" >> "$run/status"
                ;;
            *) failed=$((failed + 1)) ;;
        esac
    done < "$run/commands"
    local secs
    secs=$(sed -n 's/.*timed out, \([0-9]*\)s$/\1/p' "$run"/summary-* 2>/dev/null | sort -n | tail -n1)
    echo "HIL summary (uml, $guests guests): $n commands, $passed passed, $failed failed, $timed_out timed out, $missing not run, ${secs:-?}s" > "$run/summary"
    [ "$passed" = "$n" ] || { [ "$status" != 0 ] || status=1; }
}

# --- 4. QEMU guest -------------------------------------------------------------------------------
# Modules of Debian's kernel, in load order (no modules.dep is shipped in the initramfs: load by path).
modules=(
    net/can/can.ko
    net/can/can-raw.ko
    net/can/can-bcm.ko
    drivers/net/can/dev/can-dev.ko
    drivers/net/can/vcan.ko
    drivers/virtio/virtio_ring.ko
    drivers/virtio/virtio.ko
    drivers/virtio/virtio_pci_modern_dev.ko
    drivers/virtio/virtio_pci_legacy_dev.ko
    drivers/virtio/virtio_pci.ko
    fs/netfs/netfs.ko
    fs/fscache/fscache.ko
    net/9p/9pnet.ko
    net/9p/9pnet_virtio.ko
    fs/9p/9p.ko
)

kernel_version() {
    if [ -n "${CLAMPD_HIL_KERNEL:-}" ]; then
        echo "$CLAMPD_HIL_KERNEL"
        return
    fi
    local v
    v=$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/.*Depends: linux-image-\([0-9].*-amd64\)$/\1/p' | head -n1)
    if [ -z "$v" ] && is_root; then
        apt_update
        v=$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/.*Depends: linux-image-\([0-9].*-amd64\)$/\1/p' | head -n1)
    fi
    if [ -z "$v" ]; then
        # Offline: fall back to the newest cached kernel.
        v=$(find "$hil" -maxdepth 1 -type d -name 'kernel-*' -printf '%f\n' 2>/dev/null | sed 's/^kernel-//' | sort -V | tail -n1)
    fi
    [ -n "$v" ] || die "cannot tell which Debian kernel to use (apt-cache depends linux-image-amd64 names none; set CLAMPD_HIL_KERNEL)"
    echo "$v"
}

# Downloads linux-image-<version> with apt-get download and keeps vmlinuz and the modules above.
fetch_kernel() {
    local ver=$1 dir=$hil/kernel-$1
    if [ -f "$dir/vmlinuz" ] && [ -f "$dir/complete" ]; then
        local m have=1
        for m in "${modules[@]}"; do
            [ -f "$dir/modules/$(basename "$m")" ] || have=0
        done
        [ "$have" = 1 ] && return 0
    fi
    say "fetching Debian kernel $ver (cached in $dir)"
    local tmp
    tmp=$(mktemp -d "$hil/fetch.XXXXXX")
    (cd "$tmp" && apt-get download "linux-image-$ver" >&2) || {
        rm -rf "$tmp"
        die "apt-get download linux-image-$ver failed (network? apt-get update?)"
    }
    local members=("./boot/vmlinuz-$ver")
    local m
    for m in "${modules[@]}"; do
        members+=("./lib/modules/$ver/kernel/$m")
    done
    dpkg-deb --fsys-tarfile "$tmp"/linux-image-*.deb | tar -x -C "$tmp" "${members[@]}" ||
        die "linux-image-$ver lacks a module the guest needs (one of ${modules[*]})"
    rm -rf "$dir"
    mkdir -p "$dir/modules"
    mv "$tmp/boot/vmlinuz-$ver" "$dir/vmlinuz"
    for m in "${modules[@]}"; do
        mv "$tmp/lib/modules/$ver/kernel/$m" "$dir/modules/"
    done
    rm -rf "$tmp"
    touch "$dir/complete"
}

# The uncompressed ELF kernel (vmlinux), which QEMU boots through its PVH entry point: that skips
# the xz decompression of vmlinuz, which takes ~7 s under TCG. Empty result: boot vmlinuz.
pvh_kernel() {
    local dir=$hil/kernel-$1
    if [ "${CLAMPD_HIL_PVH:-1}" != 1 ] || ! command -v xz >/dev/null 2>&1; then
        return 0
    fi
    if [ ! -f "$dir/vmlinux" ] && [ ! -f "$dir/vmlinux.unusable" ]; then
        local pos
        pos=$(grep -abo $'\xfd7zXZ\x00' "$dir/vmlinuz" | head -n1 | cut -d: -f1 || true)
        if [ -n "$pos" ] && xz -dc --single-stream < <(tail -c +$((pos + 1)) "$dir/vmlinuz") > "$dir/vmlinux.part" 2>/dev/null &&
            [ "$(head -c 4 "$dir/vmlinux.part" | od -An -c | tr -d ' ')" = '177ELF' ]; then
            mv "$dir/vmlinux.part" "$dir/vmlinux"
        else
            rm -f "$dir/vmlinux.part"
            touch "$dir/vmlinux.unusable"
        fi
    fi
    [ -f "$dir/vmlinux" ] && echo "$dir/vmlinux"
    return 0
}

# Builds the busybox initramfs (cached by a hash of everything that goes into it).
build_initrd() {
    local ver=$1 kdir=$hil/kernel-$1 busybox
    busybox=$(command -v busybox)
    local key
    key=$( {
        echo "$ver"
        printf '%s\n' "${modules[@]}"
        cat "$hil_src/init.sh"
        sha256sum "$busybox"
    } | sha256sum | cut -c1-16)
    initrd=$hil/initrd-$ver-$key.gz
    [ -f "$initrd" ] && return 0
    say "building the initramfs $initrd"
    local tmp
    tmp=$(mktemp -d "$hil/initrd.XXXXXX")
    mkdir -p "$tmp"/{bin,dev,proc,sys,host,tmp,modules}
    cp "$busybox" "$tmp/bin/busybox"
    ln -s busybox "$tmp/bin/sh"
    cp "$hil_src/init.sh" "$tmp/init"
    chmod 755 "$tmp/init"
    local m
    : > "$tmp/modules/order"
    for m in "${modules[@]}"; do
        cp "$kdir/modules/$(basename "$m")" "$tmp/modules/"
        basename "$m" >> "$tmp/modules/order"
    done
    if is_root; then
        mknod "$tmp/dev/console" c 5 1
    fi
    (cd "$tmp" && find . | cpio -o -H newc --quiet | gzip -1 > "$initrd.part")
    mv "$initrd.part" "$initrd"
    rm -rf "$tmp"
}

run_qemu() {
    set_pace 0.02
    ensure_tools qemu-system-x86_64 qemu-system-x86 cpio cpio ip iproute2 dpkg-deb dpkg \
        apt-get apt flock util-linux
    # A static busybox (ldd fails on a static executable): the initramfs has no libc.
    if ! command -v busybox >/dev/null 2>&1 || ldd "$(command -v busybox)" >/dev/null 2>&1; then
        if is_root; then
            say "installing busybox-static"
            apt_update
            DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends busybox-static >&2 ||
                die "apt-get install busybox-static failed"
        else
            die "a static busybox is missing (Debian package busybox-static)"
        fi
    fi
    local ver
    ver=$(kernel_version)
    # Concurrent runs share the cache: one at a time fetches and builds.
    exec 9>"$hil/.cache.lock"
    flock 9
    fetch_kernel "$ver"
    build_initrd "$ver"
    local kernel firmware=()
    kernel=$(pvh_kernel "$ver")
    flock -u 9
    case "$repo$run" in *' '*) die "the repository path must not contain spaces (it goes on the kernel command line)" ;; esac
    [ -n "$kernel" ] || kernel=$hil/kernel-$ver/vmlinuz
    # qboot (shipped with Debian's QEMU) starts in a fraction of SeaBIOS's time.
    for rom in /usr/share/qemu/qboot.rom /usr/share/seabios/qboot.rom; do
        if [ -f "$rom" ] && [ "${CLAMPD_HIL_QBOOT:-1}" = 1 ]; then
            firmware=(-bios "$rom")
            break
        fi
    done
    local t_boot
    t_boot=$(date +%s)
    say "booting the QEMU guest (kernel $ver as $(basename "$kernel"), accel $accel); serial log: $run/serial.log"
    set +e
    timeout --kill-after=10 "$guest_timeout" qemu-system-x86_64 \
        -accel "$accel" -cpu "$cpu" -m "$mem" -smp "$smp" \
        -display none -monitor none -no-reboot -nic none \
        -chardev "stdio,id=con,signal=off,logfile=$run/serial.log" -serial chardev:con \
        "${firmware[@]}" -kernel "$kernel" -initrd "$initrd" \
        -append "console=ttyS0 panic=-1 quiet loglevel=3 clampd.job=$hil_src/guest-job.sh clampd.results=$run" \
        -virtfs local,path=/,mount_tag=host,security_model=none,readonly=on,multidevs=remap \
        -virtfs "local,path=$run,mount_tag=results,security_model=none,multidevs=remap" \
        -device isa-debug-exit,iobase=0xf4,iosize=0x04 </dev/null
    local qrc=$?
    set -e
    say "guest ran $(($(date +%s) - t_boot)) s"
    if [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
        die "the guest did not finish within ${guest_timeout}s (serial log: $run/serial.log)"
    fi
    local file_status=""
    [ -f "$run/guest-status" ] && file_status=$(cat "$run/guest-status")
    if [ $((qrc % 2)) = 1 ]; then
        local port_status=$(((qrc - 1) / 2))
        if [ -n "$file_status" ] && [ "$file_status" != "$port_status" ]; then
            die "guest exit status disagrees: result file $file_status, isa-debug-exit $port_status"
        fi
        status=$port_status
        case "$status" in
            120) die "the guest could not load a kernel module (serial log: $run/serial.log)" ;;
            121) die "the guest's kernel command line lacks clampd.job= or clampd.results=" ;;
            122) die "the guest could not mount the host root over 9p (serial log: $run/serial.log)" ;;
            123) die "the guest could not mount the results export (serial log: $run/serial.log)" ;;
        esac
        return 0
    fi
    if [ -n "$file_status" ]; then
        status=$file_status
        return 0
    fi
    die "the guest stopped without reporting a result (qemu exit $qrc; serial log: $run/serial.log)"
}

case "$mode" in
    native) native_vcan || die "CLAMPD_HIL_MODE=native but the kernel has no vcan (modprobe vcan failed)" ;;
    uml | qemu | auto) ;;
    *) die "CLAMPD_HIL_MODE must be auto, native, uml or qemu, not '$mode'" ;;
esac

# run_native, run_uml and run_qemu set $status (the tests' exit status); harness failures exit
# through die.
status=1
if [ "$mode" = native ] || { [ "$mode" = auto ] && native_vcan; }; then
    run_native
elif [ "$mode" = qemu ]; then
    if ! command -v apt-get >/dev/null 2>&1 && ! command -v qemu-system-x86_64 >/dev/null 2>&1; then
        die "CLAMPD_HIL_MODE=qemu and qemu-system-x86_64 is missing (no apt-get to install it)"
    fi
    run_qemu
else
    [ "$mode" = auto ] && say "kernel has no vcan (socket(AF_CAN) unsupported here): using a User-mode Linux guest"
    run_uml
fi

# The durations of the tests that passed, for the next run's order (target/hil/durations; the
# entries of tests not run this time are kept).
record_durations() {
    [ -f "$run/status" ] || return 0
    local new=$run/durations.new
    sed -n 's/^HIL: \[[0-9]*\] PASS in \([0-9]*\)s: .*\/\([a-z_0-9]*\)-[0-9a-f]\{16\} --exact \([^ ]*\) .*/\2::\3 \1/p' \
        "$run/status" > "$new" 2>/dev/null || return 0
    [ -s "$new" ] || return 0
    if [ -f "$hil/durations" ]; then
        awk 'NR == FNR { seen[$1] = 1; print; next } !($1 in seen)' "$new" "$hil/durations" > "$new.all"
    else
        cp "$new" "$new.all"
    fi
    mv "$new.all" "$hil/durations"
    rm -f "$new"
}
record_durations || true

summary="(no summary: see $run)"
[ -f "$run/summary" ] && summary=$(cat "$run/summary")
echo "$summary"
if [ -f "$run/status" ]; then
    grep -v '\] PASS in' "$run/status" >&2 || true
fi
echo "hil: results in $run (exit $status, total $(elapsed) s)"
exit "$status"
