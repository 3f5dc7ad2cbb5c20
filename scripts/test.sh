#!/usr/bin/env bash
# The one command that runs every check of the project: formatting, lints, every test, and the vcan
# hardware-in-the-loop suite (in a QEMU guest with Debian's kernel when this kernel has no CAN; it
# installs what it needs when run as root).
# Usage: scripts/test.sh        (from anywhere)
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy (deny warnings)"
cargo clippy --workspace --all-targets -- -D warnings
# The workspace tests read the candump log back with can-utils' log2asc (an independent reader);
# on a fresh machine it is installed here, before them (hil.sh installs the rest it needs).
if ! command -v log2asc >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "== installing can-utils (log2asc)"
        apt-get update >&2
        DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends can-utils >&2
    else
        echo "test.sh: log2asc is missing (Debian package can-utils); run as root on Debian to install it" >&2
        exit 1
    fi
fi
# The MCAP telemetry test reads a recording back with python `mcap` and validates its messages with
# `jsonschema` (PyPI, independent of clampd's code); on a fresh machine they are installed here.
# Without them that test fails, it does not skip.
if ! python3 -c 'import mcap.reader, jsonschema' >/dev/null 2>&1; then
    echo "== installing python mcap and jsonschema (independent MCAP reader and schema check)"
    # (--break-system-packages only where a Debian python refuses user installs, PEP 668.)
    python3 -m pip install --quiet 'mcap>=1.2' 'jsonschema>=4.18' >&2 ||
        python3 -m pip install --quiet --break-system-packages 'mcap>=1.2' 'jsonschema>=4.18' >&2 || {
        echo "test.sh: could not install python mcap and jsonschema (pip install mcap jsonschema)" >&2
        exit 1
    }
fi
echo "== cargo test (workspace: unit, integration, the paper's experiments in closed loop)"
cargo test --workspace
echo "== vcan hardware-in-the-loop suite"
scripts/hil.sh
