#!/usr/bin/env bash
# Runs one scenario on the multi-process testbed end to end: the scheduler, the
# master and N slaves as separate processes sharing one run directory, then merges
# their outputs into trace.csv and summary.json and prints the summary table.
# Builds the binaries, then hands over to `teleop-launch run` (launch/src/run.rs),
# which does the rest; `scripts/run.sh --help` lists every flag.
#
#   scripts/run.sh [--scenario NAME|FILE] [--protocol rr|tod] [--sampling S]
#                  [--duration S] [--slaves N] [--clock realtime|lockstep]
#                  [--prefix P] [--out DIR] [--uncertified] [--no-report]
#                  [--transport iceoryx2|udp] [--rt-profile none|soft|strict]
#                  [--stagger] [--fifo PRIO] [--cpu N] [--mlockall]
#                  [--dma-latency] [--attribute-late] [--trace-sched] [--quiet]
#                  [--join-timeout S]
#                  [--loss P] [--spike P:DELAY] [--outage I:FROM:TO] [--fault-seed S]
#                  [--link-timeout N] [--netns] [--netns-skew S]
#                  [--time-base monotonic|realtime|tai]
#                  [--hosts FILE --host NAME]   (real hosts: the same command on each)
#
# Exit code: 0 when every process exited 0 and the merged run is complete and did
# not diverge; 1 when a process failed, the watchdog fired or the merge found a
# diverged or incomplete run; 2 for bad options; 130/143 after Ctrl-C/SIGTERM.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
netns=
# --netns and --hosts both need iceoryx2's Zenoh tunnel (deps.sh --netns).
for a in "$@"; do
  case "$a" in --netns | --hosts | --hosts=*) netns=--netns ;; esac
done
(
  cd "$root"
  scripts/deps.sh $netns
  # A no-op `cargo build` takes 0.17–0.3 s here (measured), most of a fast run's
  # start: it is skipped when every binary is there and no file of the
  # workspace (outside target/, runs/ and .git) is newer than the stamp of the last
  # build this script ran. The stamp is made before cargo starts (one per process:
  # the tests run several of these at once), so that a file saved during the build
  # is newer than it and the next run builds again. A change only cargo sees (the
  # toolchain, RUSTFLAGS) needs the stamp removed: rm target/release/.run.sh-built.
  stamp=target/release/.run.sh-built
  bins=(master slave scheduler teleop teleop-certify teleop-launch)
  fresh=0
  if [ -e "$stamp" ]; then
    fresh=1
    for b in "${bins[@]}"; do [ -x "target/release/$b" ] || fresh=0; done
    newer=$(find . \( -path ./target -o -path ./runs -o -path ./.git \) -prune -o \
      -type f -newer "$stamp" -print -quit) || newer="(find failed)"
    [ -z "$newer" ] || fresh=0
  fi
  if [ "$fresh" = 0 ]; then
    mkdir -p target/release
    touch "$stamp.$$"
    cargo build --release --locked -q -p master -p slave -p scheduler -p teleop \
      -p teleop-certify -p teleop-launch || { rm -f "$stamp.$$"; exit 1; }
    mv -f "$stamp.$$" "$stamp"
  fi
)
# From the caller's directory: relative paths on the command line mean it. The
# launcher keeps this script's pid and name (`pgrep -f run.sh` still finds it).
exec -a "$0" "$root/target/release/teleop-launch" run "$@"
