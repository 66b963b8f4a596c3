#!/usr/bin/env bash
# Installs the Debian packages the build and the benchmarks need, when missing.
# As root it runs apt-get; otherwise it prints the exact command and fails.
#
#   scripts/deps.sh           the build, the tests, the benchmarks
#   scripts/deps.sh --netns   also what `run.sh --netns` needs: iproute2 and
#                             iceoryx2's Zenoh tunnel (`iox2-link-tunnel-zenoh`,
#                             cargo install: about 8 minutes on 2 cores, once),
#                             and tmux for the live view's terminal test (CI)
set -euo pipefail
netns=0
[ "${1:-}" = "--netns" ] && netns=1
pkgs=(libopenblas-dev libgfortran-12-dev rt-tests)
[ "$netns" = 1 ] && pkgs+=(iproute2 util-linux tmux)
need=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" -eq 0 ]; then
    echo "deps: installing ${need[*]}" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "deps: missing Debian packages; run: sudo apt-get install -y ${need[*]}" >&2
    exit 1
  fi
fi
if [ "$netns" = 1 ]; then
  tunnel=iox2-link-tunnel-zenoh
  if ! command -v "$tunnel" >/dev/null && [ ! -x "$HOME/.cargo/bin/$tunnel" ]; then
    echo "deps: installing $tunnel (iceoryx2's Zenoh tunnel, about 8 minutes on 2 cores)" >&2
    cargo install --locked -q iceoryx2-integrations-zenoh-link-tunnel-cli --version 0.10.0
  fi
fi
