# shellcheck shell=bash disable=SC2034 # launch is used by the scripts that source this
# Sourced by the launch scripts (run.sh, soak.sh) from the repository root.

die() { # exit code, message
  echo "$(basename "$0"): $2" >&2
  exit "$1"
}

# Asynchronous commands of a script start with SIGINT ignored; `"${launch[@]}" cmd &`
# gives a process the default disposition so a forwarded Ctrl-C reaches even one
# without a handler.
launch=()
if env --default-signal=INT true 2>/dev/null; then
  launch=(env '--default-signal=INT,TERM')
fi
