#!/usr/bin/env bash
# Benchmark (not a test) of a whole lockstep run. `scripts/bench-lockstep.sh --help`.
set -euo pipefail
usage() {
  cat <<'HELP'
scripts/bench-lockstep.sh: the whole `scripts/run.sh --clock lockstep` command, timed.

  scripts/bench-lockstep.sh [--slaves N] [--duration S] [--runs K] [--vs TREE]
                            [--prefix P] [--help]

Times `scripts/run.sh --clock lockstep --no-report --quiet --uncertified --slaves N
--duration S` (default N = 32, S = 60: #13's target of 20× real time) K times
(default 5) after one warm-up, each run into a fresh directory; the previous run's
directory is deleted before the clock starts. Prints each run's wall time, the median
and the simulated seconds per wall second. `--uncertified` because N = 32 of the
built-in scenario is not certified (such a run's provenance says `forced`).

  --vs TREE   another checkout of this repository (an older build, say): its
              scripts/run.sh runs in turn with this one's (A B A B ...), and the
              median of the pairwise ratios this/TREE is printed; pairing keeps the
              ratio meaningful while the machine's speed drifts
  --prefix P  the runs' service prefixes: P-w (warm-up), P-1, P-2, … and with --vs
              P-vw, P-v1, … (default: run.sh's own)
The runs write their trace.csv (about 460 MB for the default) under ${TMPDIR:-/tmp}.
A benchmark: the figures move with the machine; quote the ratio of a --vs run.
HELP
}
fail() {
  echo "bench-lockstep.sh: $*" >&2
  exit 2
}
slaves=32 duration=60 runs=5 vs="" prefix=""
while [ $# -gt 0 ]; do
  case $1 in
    --help | -h) usage; exit 0 ;;
    --slaves | --duration | --runs | --vs | --prefix)
      [ $# -ge 2 ] || fail "$1 needs a value"
      case $1 in
        --slaves) slaves=$2 ;;
        --duration) duration=$2 ;;
        --runs) runs=$2 ;;
        --vs) vs=$2 ;;
        --prefix) prefix=$2 ;;
      esac
      shift 2
      ;;
    *) fail "unknown flag \`$1\` (allowed: --slaves, --duration, --runs, --vs, --prefix, --help)" ;;
  esac
done
[[ $slaves =~ ^[0-9]+$ ]] && [ "$slaves" -ge 2 ] && [ "$slaves" -le 64 ] ||
  fail "--slaves \`$slaves\`: a whole number from 2 to 64 is allowed"
[[ $duration =~ ^[0-9]+(\.[0-9]+)?$ ]] && awk -v d="$duration" 'BEGIN { exit !(d > 0 && d <= 3600) }' ||
  fail "--duration \`$duration\`: seconds, more than 0 and at most 3600, are allowed"
[[ $runs =~ ^[0-9]+$ ]] && [ "$runs" -ge 1 ] && [ "$runs" -le 100 ] ||
  fail "--runs \`$runs\`: a whole number from 1 to 100 is allowed"
[ -z "$prefix" ] || [[ $prefix =~ ^[A-Za-z0-9_-]{1,40}$ ]] ||
  fail "--prefix \`$prefix\`: 1 to 40 letters, digits, '-' or '_' are allowed"
here=$(cd "$(dirname "$0")/.." && pwd)
if [ -n "$vs" ]; then
  [ -f "$vs/scripts/run.sh" ] || fail "--vs \`$vs\`: a checkout of this repository (with scripts/run.sh) is allowed"
  vs=$(cd "$vs" && pwd)
fi
work=$(mktemp -d "${TMPDIR:-/tmp}/bench-lockstep.XXXXXX")
trap 'rm -rf "$work"' EXIT

# One whole command (TREE, TAG of its prefix), its run directory deleted first and
# outside the clock; prints the wall time in ns. A failed run stops the benchmark with its log.
one() {
  local tree=$1 tag=$2 out=$work/run
  rm -rf "$out"
  local s e named=()
  [ -z "$prefix" ] || named=(--prefix "$prefix-$tag")
  s=$(date +%s%N)
  if ! bash "$tree/scripts/run.sh" --clock lockstep --no-report --quiet --uncertified \
    --slaves "$slaves" --duration "$duration" --out "$out" "${named[@]}" >"$work/log" 2>&1; then
    echo "bench-lockstep.sh: $tree/scripts/run.sh failed:" >&2
    cat "$work/log" >&2
    exit 1
  fi
  e=$(date +%s%N)
  echo $((e - s))
}
median() { sort -g | awk '{ v[NR] = $1 } END { print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2 }'; }
secs() { awk -v ns="$1" 'BEGIN { printf "%.3f", ns / 1e9 }'; }

echo "bench-lockstep.sh: N = $slaves, $duration s simulated, $runs runs after a warm-up${vs:+, against $vs}" >&2
one "$here" w >/dev/null
[ -z "$vs" ] || one "$vs" vw >/dev/null
: >"$work/a"
: >"$work/b"
: >"$work/r"
if [ -z "$vs" ]; then
  printf '%4s %9s\n' run wall_s
else
  printf '%4s %9s %9s %7s\n' run wall_s vs_s ratio
fi
for k in $(seq 1 "$runs"); do
  a=$(one "$here" "$k")
  echo "$a" >>"$work/a"
  if [ -z "$vs" ]; then
    printf '%4d %9s\n' "$k" "$(secs "$a")"
  else
    b=$(one "$vs" "v$k")
    echo "$b" >>"$work/b"
    r=$(awk -v a="$a" -v b="$b" 'BEGIN { printf "%.3f", a / b }')
    echo "$r" >>"$work/r"
    printf '%4d %9s %9s %7s\n' "$k" "$(secs "$a")" "$(secs "$b")" "$r"
  fi
done
ma=$(median <"$work/a")
x=$(awk -v d="$duration" -v ns="$ma" 'BEGIN { printf "%.1f", d / (ns / 1e9) }')
if [ -z "$vs" ]; then
  echo "median $(secs "$ma") s: ${x}× real time"
else
  mb=$(median <"$work/b")
  xb=$(awk -v d="$duration" -v ns="$mb" 'BEGIN { printf "%.1f", d / (ns / 1e9) }')
  echo "median $(secs "$ma") s (${x}× real time) against $(secs "$mb") s (${xb}×): ratio $(median <"$work/r")"
fi
