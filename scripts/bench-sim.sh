#!/usr/bin/env bash
# Benchmark (not a test) of the reference simulator. `scripts/bench-sim.sh --help`.
set -euo pipefail
usage() {
  cat <<'HELP'
scripts/bench-sim.sh: simulated seconds per wall second of `teleop sim`.

  scripts/bench-sim.sh [--protocol rr|tod] [--help]

The 20 s free-motion scenario at dt = 1 ms for N = 2, 3, 8, 32, 128, without writing
the trace (every step still feeds the summary); best of 5 runs of the whole command
(process start included). Other flags go to `teleop sim` as they are.
HELP
}
for a in "$@"; do
  case $a in --help | -h) usage; exit 0 ;; esac
done
cd "$(dirname "$0")/.."
# The same package set as scripts/run.sh: another set unifies other features of the
# shared dependencies and rebuilds an already-built tree (~80 s).
cargo build --release --locked -q -p master -p slave -p scheduler -p teleop \
  -p teleop-certify -p teleop-launch
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
printf '%6s %12s %14s\n' N wall_s x_real_time
for n in 2 3 8 32 128; do
  best=""
  for _ in 1 2 3 4 5; do
    s=$(date +%s.%N)
    target/release/teleop sim --slaves "$n" --trace-every 1000000000 --out "$out/n$n" --quiet "$@"
    e=$(date +%s.%N)
    t=$(echo "$e - $s" | bc -l)
    if [ -z "$best" ] || [ "$(echo "$t < $best" | bc -l)" = 1 ]; then best=$t; fi
  done
  printf '%6s %12.4f %14.0f\n' "$n" "$best" "$(echo "20 / $best" | bc -l)"
done
