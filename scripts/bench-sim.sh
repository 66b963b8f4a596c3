#!/usr/bin/env bash
# Benchmark (not a test) of the reference simulator. `scripts/bench-sim.sh --help`.
set -euo pipefail
usage() {
  cat <<'HELP'
scripts/bench-sim.sh: simulated seconds per wall second of `teleop sim`.

  scripts/bench-sim.sh [--vs DIR] [--protocol rr|tod] [--help]

The 20 s free-motion scenario at dt = 1 ms for N = 2, 3, 8, 32, 128, without writing
the trace (every step still feeds the summary); best of 5 runs of the whole command
(process start and the certificate included: after the first run of a scenario its
verdict comes from the cache, teleop/src/certificate.rs). Other flags go to
`teleop sim` as they are.

  --vs DIR   a directory holding another build's `teleop` (and its `teleop-certify`),
             e.g. an older checkout's target/release: its runs alternate with this
             build's (A B A B ...), and both are printed with the speed-up (DIR's
             best wall time over this build's)
HELP
}
fail() {
  echo "bench-sim.sh: $*" >&2
  exit 2
}
vs="" pass=()
while [ $# -gt 0 ]; do
  case $1 in
    --help | -h) usage; exit 0 ;;
    --vs)
      [ $# -ge 2 ] || fail "--vs needs a value"
      vs=$2
      shift 2
      ;;
    *) pass+=("$1"); shift ;;
  esac
done
if [ -n "$vs" ]; then
  [ -x "$vs/teleop" ] || fail "--vs \`$vs\`: a directory with a built \`teleop\` in it is allowed"
  vs=$(cd "$vs" && pwd)
fi
cd "$(dirname "$0")/.."
# The same package set as scripts/run.sh: another set unifies other features of the
# shared dependencies and rebuilds an already-built tree (~80 s).
cargo build --release --locked -q -p master -p slave -p scheduler -p teleop \
  -p teleop-certify -p teleop-launch
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
# The wall time (s) of one whole `teleop sim` of N slaves by the binary $1.
one() {
  local s e
  s=$(date +%s.%N)
  "$1" sim --slaves "$2" --trace-every 1000000000 --out "$out/n$2" --quiet "${pass[@]}"
  e=$(date +%s.%N)
  echo "$e - $s" | bc -l
}
less() { [ "$(echo "$1 < $2" | bc -l)" = 1 ]; }
if [ -z "$vs" ]; then
  printf '%6s %12s %14s\n' N wall_s x_real_time
else
  printf '%6s %12s %14s %12s %14s %10s\n' N wall_s x_real_time vs_wall_s vs_x_real_time speedup
fi
for n in 2 3 8 32 128; do
  best="" vbest=""
  for _ in 1 2 3 4 5; do
    t=$(one target/release/teleop "$n")
    if [ -z "$best" ] || less "$t" "$best"; then best=$t; fi
    if [ -n "$vs" ]; then
      t=$(one "$vs/teleop" "$n")
      if [ -z "$vbest" ] || less "$t" "$vbest"; then vbest=$t; fi
    fi
  done
  if [ -z "$vs" ]; then
    printf '%6s %12.4f %14.0f\n' "$n" "$best" "$(echo "20 / $best" | bc -l)"
  else
    printf '%6s %12.4f %14.0f %12.4f %14.0f %9.2fx\n' "$n" "$best" "$(echo "20 / $best" | bc -l)" \
      "$vbest" "$(echo "20 / $vbest" | bc -l)" "$(echo "$vbest / $best" | bc -l)"
  fi
done
