#!/usr/bin/env bash
# The test suite, exactly as CI runs it: system packages, a release build of every
# binary (the end-to-end tests run them), then every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/deps.sh
cargo build --workspace --release --locked
cargo test --workspace --release --locked
