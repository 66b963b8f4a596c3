#!/usr/bin/env bash
# The jitter benchmark (never a test): in one go, interleaved, idle and under a
# background CPU load this script starts and stops itself,
#   (a) cyclictest at the robots' rate (1 kHz) and duration: the OS's wake-up floor;
#   (b) the testbed over iceoryx2;  (c) the testbed over UDP loopback;
# for N = 3, then the testbed over iceoryx2 for N = 2, 8, 16, 32. Writes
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

python3 - "$work" "$out" "$duration" "$policy" <<'PY'
import json, os, sys
work, out, duration, policy = sys.argv[1:5]

def hgrm_q(path, q):
    rows = []
    for line in open(path):
        f = line.split()
        if len(f) >= 2 and not line.startswith('#'):
            try: rows.append((float(f[0]), float(f[1])))
            except ValueError: pass
    for v, p in rows:
        if p >= q: return v
    return rows[-1][0] if rows else float('nan')

def run(name):
    p = os.path.join(work, name, 'summary.json')
    if not os.path.exists(p): return None
    return json.load(open(p))

def robots(s):
    return {k: v for k, v in (s.get('processes') or {}).items() if k != 'scheduler' and v}

def pooled(s, metric, key):
    vals = [v['latency'][metric][key] / 1000 for v in robots(s).values() if metric in v.get('latency', {})]
    return sorted(vals)[len(vals) // 2] if vals else float('nan')

def overrun_pct(s):
    r = robots(s).values()
    steps = sum(v.get('steps', 0) for v in r)
    return 100.0 * sum(v.get('overruns', 0) for v in r) / steps if steps else float('nan')

def transport(s, key):
    sch = (s.get('processes') or {}).get('scheduler') or {}
    t = sch.get('latency', {}).get('transport')
    return t[key] / 1000 if t else float('nan')

lines = ["# Benchmarks", "",
         f"`scripts/bench.sh --duration {duration}`, policy {policy}, on this machine "
         "(a 2-core VM whose host pauses it: tails past p99 belong to the VM). "
         "Latencies in µs. Wake-up: the median over the robot processes of each one's "
         "percentile; transport: robot → scheduler sample latency (send timestamp to "
         "receive), the scheduler spinning from s_k while it waits for the samples.", "",
         "## N = 3, idle and loaded", "",
         "| case | wake p50 | wake p99 | cyclictest p50 | cyclictest p99 | wake p50 ratio | wake p99 ratio | transport p50 | transport p99 | UDP p50 | UDP p99 | UDP/iox p50 | overruns % |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
for load in ['idle', 'loaded']:
    iox, udp = run(f'iox-{load}'), run(f'udp-{load}')
    ct = os.path.join(work, f'ct-{load}', 'cyclictest.hgrm')
    if not iox or not os.path.exists(ct):
        lines.append(f"| {load} | run failed, see logs | | | | | | | | | | | |"); continue
    c50, c99 = hgrm_q(ct, 0.5), hgrm_q(ct, 0.99)
    w50, w99 = pooled(iox, 'wake', 'p50'), pooled(iox, 'wake', 'p99')
    t50, t99 = transport(iox, 'p50'), transport(iox, 'p99')
    u50, u99 = (transport(udp, 'p50'), transport(udp, 'p99')) if udp else (float('nan'),) * 2
    lines.append(f"| {load} | {w50:.1f} | {w99:.1f} | {c50:.1f} | {c99:.1f} | {w50/c50:.2f}× | {w99/c99:.2f}× | "
                 f"{t50:.1f} | {t99:.1f} | {u50:.1f} | {u99:.1f} | {u50/t50:.2f}× | {overrun_pct(iox):.2f} |")
lines += ["", "## Scaling with N (iceoryx2)", "",
          "| load | N | wake p50 | wake p99 | transport p50 | transport p99 | overruns % | missed steps |", "|---|---|---|---|---|---|---|---|"]
for load in ['idle', 'loaded']:
    for n in [2, 3, 8, 16, 32]:
        s = run(f'iox-n{n}-{load}') if n != 3 else run(f'iox-{load}')
        if not s:
            lines.append(f"| {load} | {n} | run failed | | | | | |"); continue
        missed = sum(v.get('missed_steps', 0) for v in robots(s).values())
        lines.append(f"| {load} | {n} | {pooled(s,'wake','p50'):.1f} | {pooled(s,'wake','p99'):.1f} | {transport(s,'p50'):.1f} | "
                     f"{transport(s,'p99'):.1f} | {overrun_pct(s):.2f} | {missed} |")
lines += ["", "Targets (benchmark, never a test): wake p50 and p99 within 1.2× of cyclictest's; "
          "iceoryx2 transport p50 at least 2× lower than UDP's; N = 32 with overruns below 1 %."]
open(out, 'w').write("\n".join(lines) + "\n")
print("\n".join(lines))
PY
echo "raw runs in $work"
