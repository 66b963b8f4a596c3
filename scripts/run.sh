#!/usr/bin/env bash
# Runs a scenario end to end and prints its summary (default: free-motion).
# Until the multi-process testbed lands this runs the reference simulator.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/deps.sh
cargo build --release --locked -q -p teleop
exec target/release/teleop sim "$@"
