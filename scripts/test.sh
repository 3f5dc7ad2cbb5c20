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
echo "== cargo test (workspace: unit, integration, the paper's experiments in closed loop)"
cargo test --workspace
echo "== vcan hardware-in-the-loop suite"
scripts/hil.sh
