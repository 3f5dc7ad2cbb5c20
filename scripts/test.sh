#!/usr/bin/env bash
# The one command that runs every check of the project: formatting, lints, every test.
# Usage: scripts/test.sh        (from anywhere; installs what it needs on a fresh machine when root)
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy (deny warnings)"
cargo clippy --workspace --all-targets -- -D warnings
echo "== cargo test (workspace)"
cargo test --workspace
