#!/usr/bin/env bash
# The jitter benchmark (never a test). `scripts/bench.sh --help` says what it runs.
set -euo pipefail
usage() {
  cat <<'EOF'
scripts/bench.sh: the testbed's loops against the OS's own floor, in one interleaved run.

  scripts/bench.sh [--duration S] [--sittings K] [--quick] [--profiles LIST]
                   [--out FILE | --write-benchmarks] [--help]

For each sitting (default 3), idle and then under a background CPU load (one
SCHED_OTHER busy loop per CPU, started and stopped here), and for each real-time
profile (default none,strict; see README "Real-time notes"), interleaved:
  cyclictest, one thread          the OS's wake-up floor for one 1 kHz loop
  cyclictest, one thread per robot  N + 1 threads at the robots' phases and CPUs:
                                  the floor for N + 1 loops on these cores
  the testbed, N = 3, iceoryx2    scripts/run.sh --rt-profile P
  the testbed, N = 3, UDP         the same over UDP loopback
  the testbed, N = 3, traced      iceoryx2 with --trace-sched: who delayed each late
                                  wake-up (a run of its own: tracing costs the loops)
with the same set-up on both sides (policy, priority, affinity, mlockall,
/dev/cpu_dma_latency). Then, once, N = 2, 8, 16, 32 over iceoryx2 for each profile and
load (N = 32 once more, traced), and (as root, with the Zenoh tunnel installed) N = 3
across five hosts.
Every figure of the tables is the median over the sittings.

  --duration S       seconds per case (default 10)
  --sittings K       how many times the N = 3 cases are repeated (default 3)
  --quick            N = 3 idle and loaded only, one sitting
  --profiles LIST    comma-separated real-time profiles (default none,strict)
  --out FILE         the Markdown (relative to where you are; default
                     bench-<date>-<time>/BENCHMARKS.md); bench.json and the raw runs
                     (bench-runs/) go beside it
  --write-benchmarks write the committed BENCHMARKS.md and bench.json of the repository
                     (raw runs in its bench-runs/, not committed)
  --help             this text

Needs cyclictest (Debian rt-tests; scripts/deps.sh installs it as root). Exit codes:
0 written; 2 bad options.
EOF
}
caller=$PWD
root=$(cd "$(dirname "$0")/.." && pwd)
duration=10 sittings=3 quick= profiles=none,strict out= write=
need() { # flag value
  if [ -z "${2:-}" ]; then
    echo "bench.sh: $1 needs a value (see --help)" >&2
    exit 2
  fi
}
while [ $# -gt 0 ]; do
  case $1 in
    --help | -h) usage; exit 0 ;;
    --duration) need "$1" "${2:-}"; duration=$2; shift 2 ;;
    --sittings) need "$1" "${2:-}"; sittings=$2; shift 2 ;;
    --quick) quick=1; shift ;;
    --profiles) need "$1" "${2:-}"; profiles=$2; shift 2 ;;
    --out) need "$1" "${2:-}"; out=$2; shift 2 ;;
    --write-benchmarks) write=1; shift ;;
    *) echo "bench.sh: unknown option '$1' (allowed: --duration S, --sittings K, --quick, --profiles LIST, --out FILE, --write-benchmarks, --help)" >&2; exit 2 ;;
  esac
done
case $duration in '' | *[!0-9]* | 0) echo "bench.sh: --duration '$duration': allowed is a whole number of seconds ≥ 1" >&2; exit 2 ;; esac
case $sittings in '' | *[!0-9]* | 0) echo "bench.sh: --sittings '$sittings': allowed is a whole number ≥ 1" >&2; exit 2 ;; esac
IFS=, read -r -a profile_list <<<"$profiles"
for p in "${profile_list[@]}"; do
  case $p in none | soft | strict) ;; *) echo "bench.sh: --profiles '$profiles': '$p' is not a profile (allowed: none, soft, strict)" >&2; exit 2 ;; esac
done
if [ -n "$write" ] && [ -n "$out" ]; then
  echo "bench.sh: --out and --write-benchmarks exclude each other" >&2
  exit 2
fi
[ -n "$quick" ] && sittings=1
if [ -n "$write" ]; then
  out=$root/BENCHMARKS.md
elif [ -z "$out" ]; then
  out=$caller/bench-$(date +%Y%m%d-%H%M%S)/BENCHMARKS.md
fi
case $out in /*) ;; *) out=$caller/$out ;; esac
outdir=$(dirname "$out")
mkdir -p "$outdir"
work=$outdir/bench-runs
rm -rf "$work"
mkdir -p "$work"

cd "$root"
scripts/deps.sh
cargo build --release --locked -q -p master -p slave -p scheduler -p teleop -p teleop-certify -p teleop-launch
bin=$root/target/release
command -v cyclictest >/dev/null || { echo "bench.sh: cyclictest not found (apt-get install rt-tests)" >&2; exit 2; }

load_pids=()
stop_load() { for p in "${load_pids[@]}"; do kill "$p" 2>/dev/null || true; done; load_pids=(); }
trap 'stop_load' EXIT
start_load() {
  # Each busy loop names itself, so that a kernel trace tells it from our processes.
  for _ in $(seq "$(nproc)"); do (printf teleop-load >"/proc/$BASHPID/comm" 2>/dev/null || true; while :; do :; done) & load_pids+=($!); done
}
loops=$((duration * 1000))
cpus=$(taskset -pc $$ 2>/dev/null | sed 's/.*: //' || echo 0)
[ "$(id -u)" -eq 0 ] && root_user=1 || root_user=

# The cases, counted first for the progress line.
n_scaling=(2 8 16 32)
[ -n "$quick" ] && n_scaling=()
# Per sitting, load and profile: 2 cyclictest and 3 testbed cases (one traced); then
# N scaling, plus a traced N = 32 per profile and load.
n_traced=0
for n in "${n_scaling[@]}"; do [ "$n" = 32 ] && n_traced=1; done
total=$((sittings * 2 * ${#profile_list[@]} * 5 + 2 * ${#profile_list[@]} * (${#n_scaling[@]} + n_traced)))
[ -z "$quick" ] && total=$((total + 1))
done_cases=0 started=$(date +%s)
progress() { # what
  done_cases=$((done_cases + 1))
  printf 'bench.sh: [%d/%d] %s (%ds so far)\n' "$done_cases" "$total" "$1" "$(($(date +%s) - started))" >&2
}

# cyclictest with the set-up a profile gives our loops: none = SCHED_OTHER, no
# pinning, no mlockall, the system's C-states; soft = pinned, staggered;
# strict = SCHED_FIFO 2 (the robots' priority), pinned, mlockall, dma-latency 0.
# As root cyclictest runs SCHED_FIFO even at -p 0, so none/soft ask for --policy=other.
ct_setup() { # profile threads
  local t=$2
  case $1 in
    none) echo "--policy=other -p 0 --default-system -t $t --aligned=0" ;;
    soft) echo "--policy=other -p 0 --default-system -t $t -a $cpus --aligned=$((1000 / t))" ;;
    strict)
      if [ -n "$root_user" ]; then
        echo "-p 2 -m -t $t -a $cpus --aligned=$((1000 / t))"
      else
        echo "--policy=other -p 0 --default-system -t $t -a $cpus --aligned=$((1000 / t))"
      fi ;;
  esac
}
cyclic() { # dir profile threads
  mkdir -p "$1"
  # shellcheck disable=SC2046
  cyclictest -q -i 1000 -l "$loops" -h 20000 $(ct_setup "$2" "$3") >"$1.ct" 2>&1 || true
  "$bin/teleop" cyclictest-hgrm "$1.ct" "$1/cyclictest.hgrm" 2>/dev/null || true
}
testbed() { # dir profile transport slaves [--trace-sched]
  # --uncertified: large N at this h is not certified by Theorem 1 (the pre-flight
  # says so in the log); the benchmark measures timing, not stability.
  # --trace-sched: who delayed each late wake-up, in runs of their own (trace-*),
  # never the ones the tables compare with cyclictest: tracing costs the loops.
  "$bin/teleop-launch" run --duration "$duration" --transport "$3" --slaves "$4" --no-report --quiet \
    --uncertified --rt-profile "$2" --attribute-late ${5:-} --out "$1" --prefix "bench-$$-$done_cases" >"$1.log" 2>&1 || true
}

"$bin/teleop" doctor --markdown >"$work/doctor.md" 2>/dev/null || rm -f "$work/doctor.md"
for s in $(seq "$sittings"); do
  for load in idle loaded; do
    [ "$load" = loaded ] && start_load
    for p in "${profile_list[@]}"; do
      d=$work/s$s/$p
      mkdir -p "$d"
      cyclic "$d/ct1-$load" "$p" 1; progress "sitting $s, $p, $load: cyclictest, 1 thread"
      cyclic "$d/ct4-$load" "$p" 4; progress "sitting $s, $p, $load: cyclictest, 4 threads"
      testbed "$d/iox-$load" "$p" iceoryx2 3; progress "sitting $s, $p, $load: N = 3, iceoryx2"
      testbed "$d/udp-$load" "$p" udp 3; progress "sitting $s, $p, $load: N = 3, UDP"
      testbed "$d/trace-$load" "$p" iceoryx2 3 --trace-sched; progress "sitting $s, $p, $load: N = 3, iceoryx2, traced"
    done
    stop_load
  done
done
for load in idle loaded; do
  [ ${#n_scaling[@]} -eq 0 ] && break
  [ "$load" = loaded ] && start_load
  for p in "${profile_list[@]}"; do
    mkdir -p "$work/n/$p"
    for n in "${n_scaling[@]}"; do
      testbed "$work/n/$p/iox-n$n-$load" "$p" iceoryx2 "$n"; progress "$p, $load: N = $n, iceoryx2"
    done
    if [ "$n_traced" = 1 ]; then
      testbed "$work/n/$p/trace-n32-$load" "$p" iceoryx2 32 --trace-sched
      progress "$p, $load: N = 32, iceoryx2, traced"
    fi
  done
  stop_load
done

# Across hosts: five network namespaces joined by the Zenoh tunnel, each slave's
# clock skewed by 1000·i s; needs root and the tunnel, else a row says skipped.
if [ -z "$quick" ]; then
  if [ -n "$root_user" ] && { command -v iox2-link-tunnel-zenoh >/dev/null 2>&1 \
    || [ -x "$HOME/.cargo/bin/iox2-link-tunnel-zenoh" ]; }; then
    scripts/run.sh --duration "$duration" --netns --netns-skew 1000 --no-report --quiet \
      --out "$work/netns" --prefix "bench-netns-$$" >"$work/netns.log" 2>&1 || true
  else
    touch "$work/netns.skipped"
  fi
  progress "N = 3 across five hosts"
fi

# The tables and bench.json, read from the run directories through the same typed
# reader as `teleop merge` and `teleop report`.
args=(--duration "$duration" --json "$outdir/bench.json")
[ -n "$quick" ] && args+=(--quick)
"$bin/teleop" bench-table "$work" "${args[@]}" >"$out"
cat "$out"
echo "wrote $out and $outdir/bench.json; raw runs in $work" >&2
