#!/usr/bin/env bash
# Runs one scenario on the multi-process testbed end to end: the scheduler, the
# master and N slaves as separate processes sharing one run directory, then merges
# their outputs into trace.csv and summary.json and prints the summary table.
#
#   scripts/run.sh [--scenario NAME|FILE] [--protocol rr|tod] [--sampling S]
#                  [--duration S] [--slaves N] [--clock realtime|lockstep]
#                  [--prefix P] [--out DIR] [--uncertified] [--no-report]
#                  [--transport iceoryx2|udp] [--fifo PRIO] [--cpu N] [--mlockall]
#                  [--dma-latency] [--quiet] [--join-timeout S]
#                  [--loss P] [--spike P:DELAY] [--outage I:FROM:TO] [--fault-seed S]
#                  [--link-timeout N]
#
# Exit code: 0 when every process exited 0 and the merged run is complete and did
# not diverge; 1 when a process failed, the watchdog fired or the merge found a
# diverged or incomplete run; 2 for bad options; 130/143 after Ctrl-C/SIGTERM.
set -euo pipefail

usage() {
  cat <<'EOF'
usage: scripts/run.sh [--scenario NAME|FILE] [--protocol rr|tod] [--sampling S]
                      [--duration S] [--slaves N] [--clock realtime|lockstep]
                      [--prefix P] [--out DIR] [--uncertified] [--no-report]
                      [--transport iceoryx2|udp] [--fifo PRIO] [--cpu N] [--mlockall]
                      [--dma-latency] [--quiet] [--join-timeout S]
                      [--loss P] [--spike P:DELAY] [--outage I:FROM:TO] [--fault-seed S]
                      [--link-timeout N]
EOF
}

# Relative paths on the command line mean the caller's directory; everything after
# this runs from the repository root.
caller=$PWD
cd "$(dirname "$0")/.."
root=$PWD
# shellcheck source=scripts/lib.sh
. scripts/lib.sh

scenario=free-motion
protocol='' sampling='' duration='' slaves='' clock=realtime prefix='' out=''
uncertified=0 no_report=0
# Process flags passed through to every process unchanged (see `scheduler --help`).
passthrough=() faults=()
while [ $# -gt 0 ]; do
  opt=$1
  case $opt in
    --*=*) set -- "${opt%%=*}" "${opt#*=}" "${@:2}"; continue ;;
    -h | --help) usage; exit 0 ;;
    --uncertified) uncertified=1; shift; continue ;;
    --no-report) no_report=1; shift; continue ;;
    --mlockall | --dma-latency | --quiet) passthrough+=("$opt"); shift; continue ;;
    --transport | --fifo | --cpu | --join-timeout)
      [ $# -ge 2 ] || die 2 "$opt needs a value"
      passthrough+=("$opt" "$2"); shift 2; continue ;;
    # Fault injection and link supervision change the scenario: every process and the
    # certification pre-flight get them, so that the fingerprints agree.
    --loss | --spike | --outage | --fault-seed | --link-timeout)
      [ $# -ge 2 ] || die 2 "$opt needs a value"
      faults+=("$opt" "$2"); shift 2; continue ;;
    --scenario | --protocol | --sampling | --duration | --slaves | --clock | --prefix | --out)
      [ $# -ge 2 ] || die 2 "$opt needs a value"
      val=$2
      shift 2 ;;
    *) usage >&2; die 2 "unknown option '$opt'" ;;
  esac
  case $opt in
    --scenario) scenario=$val ;;
    --protocol) protocol=$val ;;
    --sampling) sampling=$val ;;
    --duration) duration=$val ;;
    --slaves) slaves=$val ;;
    --clock) clock=$val ;;
    --prefix) prefix=$val ;;
    --out) out=$val ;;
  esac
done
case $clock in realtime | lockstep) ;; *) die 2 "--clock '$clock': allowed are realtime, lockstep" ;; esac
if [ -n "$slaves" ] && ! [[ $slaves =~ ^[0-9]+$ ]]; then
  die 2 "--slaves '$slaves': a whole number of slaves (at least 2) is allowed"
fi
[ -n "$prefix" ] || prefix="run-$(date +%Y%m%d-%H%M%S)-$$"
if [ -z "$out" ]; then
  out="$root/runs/$prefix"
elif [[ $out != /* ]]; then
  out="$caller/$out"
fi

scripts/deps.sh
cargo build --release --locked -q -p master -p slave -p scheduler -p teleop
bin=$root/target/release

# A scenario file named relative to the caller: every process gets its absolute
# path. A built-in name wins over a file of the same name, as in `teleop sim`.
if [[ $scenario != /* ]] && [ -e "$caller/$scenario" ] &&
  ! "$bin/teleop" scenarios | awk '{ print $1 }' | grep -qxF -- "$scenario"; then
  scenario="$caller/$scenario"
fi
if ! shown=$("$bin/teleop" scenarios show "$scenario"); then
  die 2 "cannot read scenario '$scenario' (see the message above)"
fi
n=${slaves:-$(grep -c '^\[\[slaves\]\]' <<<"$shown" || true)}
[ -n "$duration" ] || duration=$(sed -n 's/^duration = //p' <<<"$shown")
# Real-time runs take the scenario's duration; a minute more means something hangs.
limit=$(awk -v d="$duration" 'BEGIN { printf "%d", (d > 0 ? d : 0) + 60.999 }')

# The certification pre-flight: Theorems 1 and 2 for the scenario's protocol, h and
# MAD. An uncertified run is refused (exit 1) unless --uncertified, which warns and
# goes on: the paper's own h = 1.14 s is the example in the README.
preflight() {
  local check=(--scenario "$scenario")
  [ -z "$protocol" ] || check+=(--protocol "$protocol")
  [ -z "$sampling" ] || check+=(--sampling "$sampling")
  [ -z "$slaves" ] || check+=(--slaves "$slaves")
  check+=("${faults[@]}")
  local rc=0
  "$bin/teleop" certify check "${check[@]}" || rc=$?
  case $rc in
    0) ;;
    1)
      if [ "$uncertified" = 1 ]; then
        echo "run.sh: WARNING: running an uncertified configuration (--uncertified)" >&2
      else
        die 1 "refusing an uncertified configuration; pass --uncertified to run it anyway"
      fi
      ;;
    *) die 2 "the certification check failed (exit $rc)" ;;
  esac
}
preflight

flags=(--prefix "$prefix" --out "$out" --clock "$clock" --scenario "$scenario")
[ -z "$protocol" ] || flags+=(--protocol "$protocol")
[ -z "$sampling" ] || flags+=(--sampling "$sampling")
[ -z "$duration" ] || flags+=(--duration "$duration")
[ -z "$slaves" ] || flags+=(--slaves "$slaves")
flags+=("${passthrough[@]}" "${faults[@]}")
mkdir -p "$out"


roles=() pids=() status=()
start() { # role, command…
  local role=$1
  shift
  "${launch[@]}" "$@" >"$out/$role.log" 2>&1 &
  roles+=("$role")
  pids+=($!)
  status+=('')
}

# Sends a signal to every process still running; prints their roles.
signal_all() { # signal
  local i sent=()
  for i in "${!pids[@]}"; do
    if [ -z "${status[$i]}" ] && kill -0 "${pids[$i]}" 2>/dev/null; then
      kill -s "$1" "${pids[$i]}" 2>/dev/null || true
      sent+=("${roles[$i]}")
    fi
  done
  echo "${sent[*]}"
}

interrupted=''
stop_deadline=''
# shellcheck disable=SC2317 # called from the traps below
on_signal() { # signal
  interrupted=$1
  local who
  who=$(signal_all "$1")
  echo "run.sh: SIG$1: forwarded to ${who:-nobody}; waiting for them to flush" >&2
  # Processes flush and exit on a signal; ones that do not within 15 s are killed.
  [ -n "$stop_deadline" ] || stop_deadline=$((SECONDS + 15))
}
trap 'on_signal INT' INT
trap 'on_signal TERM' TERM
# If this script dies (set -e), do not leave the processes running behind it.
trap 'signal_all KILL >/dev/null' EXIT

start scheduler "$bin/scheduler" "${flags[@]}"
start master "$bin/master" "${flags[@]}"
for ((i = 1; i <= n; i++)); do
  start "slave$i" "$bin/slave" --id "$i" "${flags[@]}"
done
echo "run.sh: $scenario, N = $n, clock $clock, prefix $prefix: ${#pids[@]} processes started; logs in $out" >&2

failed=0
deadline=$((SECONDS + limit))
watchdog=armed # armed → term (SIGTERM sent) → killed (SIGKILL sent)
term_at=0
while :; do
  running=0
  for i in "${!pids[@]}"; do
    [ -n "${status[$i]}" ] && continue
    if kill -0 "${pids[$i]}" 2>/dev/null; then
      running=1
    else
      st=0
      wait "${pids[$i]}" || st=$?
      status[i]=$st
    fi
  done
  [ "$running" -eq 1 ] || break
  if [ "$watchdog" = armed ] && [ "$SECONDS" -ge "$deadline" ]; then
    echo "run.sh: watchdog: still running after ${limit} s (duration + 60 s): $(signal_all TERM); sent SIGTERM" >&2
    watchdog=term term_at=$SECONDS failed=1
  elif [ "$watchdog" = term ] && [ "$SECONDS" -ge $((term_at + 5)) ]; then
    echo "run.sh: watchdog: still running 5 s after SIGTERM: $(signal_all KILL); sent SIGKILL" >&2
    watchdog=killed
  elif [ -n "$stop_deadline" ] && [ "$SECONDS" -ge "$stop_deadline" ]; then
    echo "run.sh: not stopped 15 s after SIG$interrupted: $(signal_all KILL); sent SIGKILL" >&2
    stop_deadline=$((SECONDS + 3600)) failed=1
  fi
  sleep 0.2 || true # a Ctrl-C reaches sleep too; the trap has handled it
done
trap - EXIT

for i in "${!pids[@]}"; do
  st=${status[$i]}
  if [ "$st" -gt 128 ] && sig=$(kill -l $((st - 128)) 2>/dev/null); then
    echo "run.sh: ${roles[$i]} died by signal SIG$sig (see $out/${roles[$i]}.log)" >&2
  elif [ "$st" -ne 0 ]; then
    echo "run.sh: ${roles[$i]} exited with status $st (see $out/${roles[$i]}.log)" >&2
  else
    continue
  fi
  failed=1
  tail -n 3 "$out/${roles[$i]}.log" | sed 's/^/    /' >&2
done

if ! "$bin/scheduler" cleanup --prefix "$prefix" >>"$out/cleanup.log" 2>&1; then
  echo "run.sh: warning: 'scheduler cleanup --prefix $prefix' failed (see $out/cleanup.log); iceoryx2 resources may be left in /dev/shm" >&2
fi

merge=0
"$bin/teleop" merge "$out" || merge=$?
# Plots and report.md; a failure here does not hide the run's own result.
if [ "$no_report" = 0 ] && [ -f "$out/trace.csv" ]; then
  "$bin/teleop" report "$out" >/dev/null || echo "run.sh: warning: teleop report failed" >&2
fi
echo "run directory: $out"

if [ -n "$interrupted" ]; then
  [ "$interrupted" = INT ] && exit 130
  exit 143
fi
[ "$failed" -eq 0 ] || exit 1
exit "$merge"
