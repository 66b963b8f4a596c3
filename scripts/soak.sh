#!/usr/bin/env bash
# Soak test of the multi-process testbed: one real-time session of --duration
# seconds while slaves are killed (SIGKILL, then restarted), stalled (SIGSTOP, then
# SIGCONT) and restarted (SIGTERM, then started again) at random, then checks that:
#   - no process hung: every process ends within duration + 60 s (watchdog);
#   - the scheduler and the master exit 0, and every slave process that was not
#     killed by the soak exits 0;
#   - `teleop check` holds: every grant accounted for, in order, none to a lost
#     slave, no stale delivery, every rejoin granted again within one RR cycle;
#   - the resident memory of the long-lived processes (scheduler, master) grows by
#     less than --rss-bound KiB between 10 s into the run and its end;
#   - nothing of the run is left in shared memory (`scheduler cleanup`).
#
#   scripts/soak.sh --duration S [--slaves N] [--protocol rr|tod] [--seed N]
#                   [--out DIR] [--rss-bound KIB] [--every S] [--no-build]
#
# --every S: a fault every 2 to S + 1 s (default 6); --no-build: use the binaries in
# target/release as they are (a long soak while the tree is being rebuilt).
#
# Writes DIR/soak.json (the figures below) and DIR/rss.csv. Exit code: 0 when every
# check holds, 1 when one fails, 2 for bad options.
set -euo pipefail

caller=$PWD
cd "$(dirname "$0")/.."
root=$PWD
# shellcheck source=scripts/lib.sh
. scripts/lib.sh

duration='' slaves=3 protocol=rr seed=1 out='' rss_bound=8192 every=6 build=1
while [ $# -gt 0 ]; do
  opt=$1
  case $opt in
    --*=*) set -- "${opt%%=*}" "${opt#*=}" "${@:2}"; continue ;;
    -h | --help) sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    --no-build) build=0; shift; continue ;;
    --duration | --slaves | --protocol | --seed | --out | --rss-bound | --every)
      [ $# -ge 2 ] || die 2 "$opt needs a value" ;;
    *) die 2 "unknown option '$opt' (see --help)" ;;
  esac
  case $opt in
    --duration) duration=$2 ;;
    --slaves) slaves=$2 ;;
    --protocol) protocol=$2 ;;
    --seed) seed=$2 ;;
    --out) out=$2 ;;
    --rss-bound) rss_bound=$2 ;;
    --every) every=$2 ;;
  esac
  shift 2
done
[ -n "$duration" ] || die 2 "--duration S is required (seconds of real time, at least 20)"
whole_at_least() { [[ $1 =~ ^[0-9]+$ ]] && [ "$1" -ge "$2" ]; }
whole_at_least "$duration" 20 ||
  die 2 "--duration '$duration': a whole number of seconds ≥ 20 is allowed"
whole_at_least "$slaves" 2 ||
  die 2 "--slaves '$slaves': a whole number ≥ 2 is allowed"
case $protocol in rr | tod) ;; *) die 2 "--protocol '$protocol': allowed are rr, tod" ;; esac
[[ $seed =~ ^[0-9]+$ ]] || die 2 "--seed '$seed': a whole number is allowed"
[[ $rss_bound =~ ^[0-9]+$ ]] || die 2 "--rss-bound '$rss_bound': KiB, a whole number"
whole_at_least "$every" 2 ||
  die 2 "--every '$every': seconds between faults, a whole number ≥ 2"

prefix="soak-$(date +%Y%m%d-%H%M%S)-$$"
if [ -z "$out" ]; then
  out="$root/runs/$prefix"
elif [[ $out != /* ]]; then
  out="$caller/$out"
fi
if [ -d "$out" ] && [ -n "$(ls -A "$out")" ]; then
  die 2 "--out '$out' is not empty: a soak's checks read every file of its run directory"
fi
mkdir -p "$out"

if [ "$build" = 1 ]; then
  scripts/deps.sh
  cargo build --release --locked -q -p master -p slave -p scheduler -p teleop
fi
bin=$root/target/release
for b in scheduler master slave teleop; do
  [ -x "$bin/$b" ] || die 2 "$bin/$b is missing (run without --no-build)"
done
RANDOM=$seed

# Every process: the default scenario, this protocol and N, a trace row every
# 100 ms (a 30 min trace at 1 kHz would be gigabytes), no live line.
flags=(--prefix "$prefix" --out "$out" --duration "$duration" --slaves "$slaves"
  --protocol "$protocol" --trace-every 100 --quiet)


# Process table: role, pid, whether the soak killed it on purpose.
roles=() pids=() killed=()
start() { # role, command…
  local role=$1 n
  shift
  n=${#roles[@]}
  "${launch[@]}" "$@" >"$out/$role.$n.log" 2>&1 &
  roles+=("$role")
  pids+=($!)
  killed+=(0)
  status+=('')
}

# Waits for process idx (which must have ended or be ending) and records its status:
# a reaped pid is never signalled again, whatever the OS gives that number next.
status=()
reap() { # idx
  local st=0
  wait "${pids[$1]}" 2>/dev/null || st=$?
  status[$1]=$st
}
slave_idx=() # slave i → index of its current process in the table
start scheduler "$bin/scheduler" "${flags[@]}"
start master "$bin/master" "${flags[@]}"
for ((i = 1; i <= slaves; i++)); do
  slave_idx[i]=${#roles[@]}
  start "slave$i" "$bin/slave" --id "$i" "${flags[@]}"
done
kill_all() {
  local idx
  for idx in "${!pids[@]}"; do
    [ -n "${status[$idx]}" ] || kill -9 "${pids[$idx]}" 2>/dev/null || true
  done
}
trap kill_all EXIT
echo "soak.sh: $duration s, N = $slaves, $protocol, seed $seed, prefix $prefix; run in $out" >&2

rss() { # pid → VmRSS in KiB, empty when gone
  awk '/^VmRSS:/ { print $2 }' "/proc/$1/status" 2>/dev/null || true
}
echo "t,role,rss_kib" >"$out/rss.csv"
sample_rss() {
  local t=$1 r
  for i in 0 1; do
    r=$(rss "${pids[$i]}")
    [ -z "$r" ] || echo "$t,${roles[$i]},$r" >>"$out/rss.csv"
  done
}

kills=0 stops=0 restarts=0 stopped_s=0 term_failures=() early=()
begin=$SECONDS
# Leave the last 10 s alone: a restarted slave needs time to join before the end.
quiet_from=$((duration - 10))
next_fault=$((5 + RANDOM % every))
next_rss=0
while [ $((SECONDS - begin)) -lt "$duration" ]; do
  now=$((SECONDS - begin))
  if [ "$now" -ge "$next_rss" ]; then
    sample_rss "$now"
    next_rss=$((now + 5))
  fi
  if [ "$now" -ge "$next_fault" ] && [ "$now" -lt "$quiet_from" ]; then
    i=$((1 + RANDOM % slaves))
    idx=${slave_idx[i]}
    pid=${pids[$idx]}
    action=$((RANDOM % 3))
    if ! kill -0 "$pid" 2>/dev/null; then
      # It ended on its own before the session did: that is a failure to report,
      # not a process to signal (its pid may already be someone else's).
      reap "$idx"
      early+=("slave$i (pid $pid) exited ${status[$idx]} on its own")
      action=0
    fi
    case $action in
      0)
        [ -n "${status[$idx]}" ] || kill -9 "$pid" 2>/dev/null || true
        # Reap it here, quietly: bash would otherwise report the kill on stderr.
        [ -n "${status[$idx]}" ] || reap "$idx"
        killed[idx]=1
        kills=$((kills + 1))
        sleep "0.$((2 + RANDOM % 8))"
        slave_idx[i]=${#roles[@]}
        start "slave$i" "$bin/slave" --id "$i" "${flags[@]}"
        restarts=$((restarts + 1))
        echo "soak.sh: t = $now s: SIGKILL slave$i (pid $pid), restarted" >&2
        ;;
      1)
        d=$((1 + RANDOM % 3))
        kill -STOP "$pid" 2>/dev/null || true
        sleep "$d"
        kill -CONT "$pid" 2>/dev/null || true
        stops=$((stops + 1)) stopped_s=$((stopped_s + d))
        echo "soak.sh: t = $now s: SIGSTOP slave$i (pid $pid) for $d s" >&2
        ;;
      2)
        kill -TERM "$pid" 2>/dev/null || true
        for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        if kill -0 "$pid" 2>/dev/null; then
          term_failures+=("slave$i (pid $pid) still running 5 s after SIGTERM")
          kill -9 "$pid" 2>/dev/null || true
        fi
        reap "$idx"
        [ "${status[$idx]}" = 0 ] || term_failures+=("slave$i (pid $pid) exited ${status[$idx]} after SIGTERM")
        killed[idx]=1
        slave_idx[i]=${#roles[@]}
        start "slave$i" "$bin/slave" --id "$i" "${flags[@]}"
        restarts=$((restarts + 1))
        echo "soak.sh: t = $now s: SIGTERM slave$i (pid $pid), restarted" >&2
        ;;
    esac
    next_fault=$((now + 2 + RANDOM % every))
  fi
  sleep 0.5
done

# Watchdog: every process ends within a minute of the session's end.
deadline=$((begin + duration + 60))
hung=()
for idx in "${!pids[@]}"; do
  [ -z "${status[$idx]}" ] || continue
  while kill -0 "${pids[$idx]}" 2>/dev/null && [ "$SECONDS" -lt "$deadline" ]; do
    sample_rss $((SECONDS - begin))
    sleep 0.5
  done
  if kill -0 "${pids[$idx]}" 2>/dev/null; then
    hung+=("${roles[$idx]} (pid ${pids[$idx]})")
    kill -9 "${pids[$idx]}" 2>/dev/null || true
  fi
  reap "$idx"
done
trap - EXIT

failed=()
[ ${#hung[@]} -eq 0 ] || failed+=("hung: ${hung[*]}")
[ ${#term_failures[@]} -eq 0 ] || failed+=("SIGTERM: ${term_failures[*]}")
[ ${#early[@]} -eq 0 ] || failed+=("ended early: ${early[*]}")
bad_exit=()
for idx in "${!pids[@]}"; do
  [ "${killed[$idx]}" = 1 ] && continue
  [ "${status[$idx]}" -eq 0 ] || bad_exit+=("${roles[$idx]}#$idx exit ${status[$idx]} (see $out/${roles[$idx]}.$idx.log)")
done
[ ${#bad_exit[@]} -eq 0 ] || failed+=("exit codes: ${bad_exit[*]}")

cleanup=$("$bin/scheduler" cleanup --prefix "$prefix" 2>&1 || true)
left=$(sed -n 's/.*; \([0-9]*\) service(s) of prefix.*/\1/p' <<<"$cleanup")
[ "${left:-1}" = 0 ] || failed+=("leftovers: $cleanup")

check_rc=0
"$bin/teleop" check "$out" >"$out/check.txt" 2>&1 || check_rc=$?
cat "$out/check.txt"
[ "$check_rc" = 0 ] || failed+=("teleop check failed (exit $check_rc)")

# RSS growth from 10 s in to the end, per long-lived process.
growth=$(awk -F, 'NR > 1 && $1 >= 10 { if (!($2 in first)) first[$2] = $3; last[$2] = $3 }
  END { for (r in first) printf "%s %d %d %d\n", r, first[r], last[r], last[r] - first[r] }' "$out/rss.csv" | sort)
while read -r role first last grow; do
  [ -n "$role" ] || continue
  [ "$grow" -lt "$rss_bound" ] || failed+=("$role RSS grew by $grow KiB (bound $rss_bound KiB)")
done <<<"$growth"

grants=0
[ ! -f "$out/grants.csv" ] || grants=$(($(wc -l <"$out/grants.csv") - 1))
rejoins=$(grep -o '"incarnation"' "$out/scheduler.stats.json" 2>/dev/null | wc -l || true)
{
  echo "{"
  echo "  \"duration_s\": $duration, \"slaves\": $slaves, \"protocol\": \"$protocol\", \"seed\": $seed,"
  echo "  \"kills\": $kills, \"stops\": $stops, \"stopped_s\": $stopped_s, \"restarts\": $restarts, \"rejoins\": $rejoins,"
  echo "  \"grants\": $grants, \"processes\": ${#pids[@]}, \"hung\": ${#hung[@]},"
  echo "  \"rss_kib\": {"
  sep=''
  while read -r role first last grow; do
    [ -n "$role" ] || continue
    printf '%s    "%s": {"at_10s": %d, "end": %d, "growth": %d}' "$sep" "$role" "$first" "$last" "$grow"
    sep=$',\n'
  done <<<"$growth"
  echo ""
  echo "  },"
  echo "  \"rss_bound_kib\": $rss_bound, \"services_left\": ${left:-null},"
  echo "  \"passed\": $([ ${#failed[@]} -eq 0 ] && echo true || echo false)"
  echo "}"
} >"$out/soak.json"

echo "soak.sh: $duration s: $kills kills, $stops stops ($stopped_s s stalled), $restarts restarts, $rejoins rejoins, $grants grants" >&2
while read -r role first last grow; do
  [ -z "$role" ] || echo "soak.sh: $role RSS $first KiB at 10 s → $last KiB at the end ($grow KiB, bound $rss_bound)" >&2
done <<<"$growth"
echo "soak.sh: ${cleanup}" >&2
if [ ${#failed[@]} -gt 0 ]; then
  printf 'soak.sh: FAILED: %s\n' "${failed[@]}" >&2
  exit 1
fi
echo "soak.sh: passed; figures in $out/soak.json" >&2
