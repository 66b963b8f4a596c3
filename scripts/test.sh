#!/usr/bin/env bash
# The test suite, exactly as CI runs it: system packages (and, as root, the Zenoh
# tunnel), a release build of every binary (the end-to-end tests run them), every
# test of the workspace, then a 2-minute soak of the process testbed with every
# process faulted (--faults all).
set -euo pipefail
cd "$(dirname "$0")/.."
# As root (CI), also what the --netns tests need: iproute2 and iceoryx2's Zenoh
# tunnel (cargo install, about 8 minutes on 2 cores the first time).
if [ "$(id -u)" -eq 0 ]; then scripts/deps.sh --netns; else scripts/deps.sh; fi
# The Python `mcap` package reads `teleop export mcap`'s file back in the export
# test (skipped with a line when it cannot be installed).
if command -v python3 >/dev/null && ! python3 -c "import mcap" 2>/dev/null; then
  python3 -m pip install -q mcap 2>/dev/null \
    || python3 -m pip install -q --break-system-packages mcap 2>/dev/null \
    || echo "test.sh: the Python package mcap could not be installed (pip); its read-back is skipped" >&2
fi
# The Python `iceoryx2` package (PyPI, 0.10 as the testbed's crate) runs
# scripts/telemetry.py against a live run in the live-view test (skipped with a line
# when it cannot be installed).
if command -v python3 >/dev/null && ! python3 -c "import iceoryx2" 2>/dev/null; then
  python3 -m pip install -q 'iceoryx2==0.10.*' 2>/dev/null \
    || python3 -m pip install -q --break-system-packages 'iceoryx2==0.10.*' 2>/dev/null \
    || echo "test.sh: the Python package iceoryx2 could not be installed (pip); the live view's Python test is skipped" >&2
fi
cargo build --workspace --release --locked
# The --netns and --hosts tests run apart, one at a time: five hosts with a tunnel
# each per run, beside the rest of the suite, would starve the tunnels on 2 cores.
cargo test --workspace --release --locked -- --skip netns:: --skip hosts::
cargo test --release --locked -p teleop-tests -p teleop-launch -- netns:: hosts:: --test-threads 1
rm -rf target/soak-ci
scripts/soak.sh --duration 120 --faults all --out target/soak-ci
