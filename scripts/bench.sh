#!/usr/bin/env bash
# The jitter benchmark (never a test): in one go, interleaved, idle and under a
# background CPU load this script starts and stops itself,
#   (a) cyclictest at the robots' rate (1 kHz) and duration: the OS's wake-up floor;
#   (b) the testbed over iceoryx2;  (c) the testbed over UDP loopback;
# for N = 3, then the testbed over iceoryx2 for N = 2, 8, 16, 32, then (as root,
# with the Zenoh tunnel installed) N = 3 across five hosts (`--netns --netns-skew
# 1000`): one-way latency, send lateness and the clock-offset error. Writes
# BENCHMARKS.md with the raw percentiles and the ratios against the baselines
# measured in the same run.
#   scripts/bench.sh [--duration S] [--out FILE]      (default 10 s per case)
set -euo pipefail
cd "$(dirname "$0")/.."
duration=10 out=BENCHMARKS.md
while [ $# -gt 0 ]; do
  case $1 in
    --duration) duration=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    *) echo "bench.sh: unknown option '$1' (allowed: --duration S, --out FILE)" >&2; exit 2 ;;
  esac
done
scripts/deps.sh
cargo build --release --locked -q -p master -p slave -p scheduler -p teleop
bin=target/release
work=$(mktemp -d "${TMPDIR:-/tmp}/bench.XXXXXX")
load_pids=()
stop_load() { for p in "${load_pids[@]}"; do kill "$p" 2>/dev/null || true; done; load_pids=(); }
trap 'stop_load' EXIT
start_load() {
  for _ in $(seq "$(nproc)"); do (while :; do :; done) & load_pids+=($!); done
}

# Same scheduling policy for the baseline and our loops: as root cyclictest runs
# SCHED_FIFO (even at -p0), so our processes get SCHED_FIFO 1 too.
if [ "$(id -u)" -eq 0 ]; then
  ct_prio=(-p 1) rt=(--fifo 1) policy="SCHED_FIFO 1"
else
  ct_prio=(-p 0) rt=() policy="SCHED_OTHER"
fi
loops=$((duration * 1000))

cyclic() { # name
  cyclictest -q -m -i 1000 -l "$loops" -h 1000 -t 1 "${ct_prio[@]}" >"$work/$1.ct" 2>&1
  mkdir -p "$work/$1"
  "$bin/teleop" cyclictest-hgrm "$work/$1.ct" "$work/$1/cyclictest.hgrm" 2>/dev/null
}
testbed() { # name transport slaves
  # --uncertified: large N at this h is not certified by Theorem 1 (the pre-flight
  # says so in the log); the benchmark measures timing, not stability.
  scripts/run.sh --duration "$duration" --transport "$2" --slaves "$3" --no-report --quiet --uncertified \
    "${rt[@]}" --out "$work/$1" --prefix "bench-$1-$$" >"$work/$1.log" 2>&1 || true
}

for load in idle loaded; do
  [ "$load" = loaded ] && start_load
  cyclic "ct-$load"
  testbed "iox-$load" iceoryx2 3
  testbed "udp-$load" udp 3
  stop_load
done
for load in idle loaded; do
  [ "$load" = loaded ] && start_load
  for n in 2 8 16 32; do testbed "iox-n$n-$load" iceoryx2 "$n"; done
  stop_load
done

# Across hosts: five network namespaces joined by the Zenoh tunnel, each slave's
# clock skewed by 1000·i s; needs root and the tunnel, else a row says skipped.
if [ "$(id -u)" -eq 0 ] && { command -v iox2-link-tunnel-zenoh >/dev/null 2>&1 \
  || [ -x "$HOME/.cargo/bin/iox2-link-tunnel-zenoh" ]; }; then
  scripts/run.sh --duration "$duration" --netns --netns-skew 1000 --no-report --quiet \
    --out "$work/netns" --prefix "bench-netns-$$" >"$work/netns.log" 2>&1 || true
else
  touch "$work/netns.skipped"
fi

# The tables, read from the run directories through the same typed reader as
# `teleop merge` and `teleop report`.
"$bin/teleop" bench-table "$work" --duration "$duration" --policy "$policy" >"$out"
cat "$out"
echo "raw runs in $work"
