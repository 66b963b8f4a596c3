#!/usr/bin/env bash
# The test suite, exactly as CI runs it: system packages, a release build of every
# binary (the end-to-end tests run them), every test of the workspace, then a
# 2-minute soak of the process testbed with every process faulted (--faults all).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/deps.sh
cargo build --workspace --release --locked
cargo test --workspace --release --locked
rm -rf target/soak-ci
scripts/soak.sh --duration 120 --faults all --out target/soak-ci
