#!/usr/bin/env bash
# Installs the Debian packages the build and the benchmarks need, when missing.
# As root it runs apt-get; otherwise it prints the exact command and fails.
set -euo pipefail
need=()
for p in libopenblas-dev libgfortran-12-dev rt-tests; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || need+=("$p")
done
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ]; then
  echo "deps: installing ${need[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq "${need[@]}" >/dev/null
else
  echo "deps: missing Debian packages; run: sudo apt-get install -y ${need[*]}" >&2
  exit 1
fi
