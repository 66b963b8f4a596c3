#!/usr/bin/env bash
# Soak test of the multi-process testbed: one real-time session of --duration
# seconds while slaves are killed (SIGKILL, then restarted), stalled (SIGSTOP, then
# SIGCONT) and restarted (SIGTERM, then started again) on a schedule drawn from
# --seed, then checks that no process hung, the exit codes, `teleop check`, the
# RSS growth of the scheduler and the master, and that nothing of the run is left in
# shared memory. Builds the binaries (unless --no-build), then hands over to
# `teleop-launch soak` (launch/src/soak.rs); `scripts/soak.sh --help` lists the flags.
#
#   scripts/soak.sh --duration S [--slaves N] [--protocol rr|tod] [--seed N]
#                   [--out DIR] [--rss-bound KIB] [--every S] [--faults slaves|all]
#                   [--no-build]
#
# --every S: a fault every 2 to S + 1 s (default 6); --no-build: use the binaries in
# target/release as they are (a long soak while the tree is being rebuilt);
# --faults all: the master (SIGKILL and restart, SIGSTOP), the scheduler (SIGSTOP)
# and one slave's link (one --outage drawn from the seed) are faulted too.
#
# Writes DIR/soak.json (the figures and the schedule) and DIR/rss.csv. Exit code: 0
# when every check holds, 1 when one fails, 2 for bad options, 130/143 after
# Ctrl-C/SIGTERM (every process killed, no checks).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
build=1
for arg in "$@"; do
  [ "$arg" != --no-build ] || build=0
done
if [ "$build" = 1 ]; then
  (
    cd "$root"
    scripts/deps.sh
    cargo build --release --locked -q -p master -p slave -p scheduler -p teleop \
      -p teleop-certify -p teleop-launch
  )
fi
launcher=$root/target/release/teleop-launch
if [ ! -x "$launcher" ]; then
  echo "soak.sh: $launcher is missing (run without --no-build)" >&2
  exit 2
fi
exec -a "$0" "$launcher" soak "$@"
