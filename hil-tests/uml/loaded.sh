#!/usr/bin/env bash
# Runs a command (and the UML guest it starts) pinned to CPU 0 beside N busy loops pinned there
# too: the loaded, noisy machine a fresh-clone CI run sometimes is, made on purpose. The guest
# then reads SYNCs late, answers TPDOs a tick late (duplicates) and wakes late, without the
# executor skipping ticks: the signature of the CI runs whose hil-tests failed on timing
# (docs/hil.md, "Reproducing a loaded guest"). Exit status: the command's.
#
#   hil-tests/uml/loaded.sh 3 bash hil-tests/run-hil.sh
set -uo pipefail
n="${1:-}"
[[ "$n" =~ ^[0-9]+$ ]] && (($# >= 2)) || {
  echo "usage: $0 BUSY-LOOPS COMMAND [ARG...]" >&2
  exit 2
}
shift
command -v taskset >/dev/null || { echo "$0: needs taskset (util-linux)" >&2; exit 2; }
pids=()
for _ in $(seq "$n"); do
  taskset -c 0 sh -c 'while :; do :; done' &
  pids+=($!)
done
trap 'kill "${pids[@]}" 2>/dev/null' EXIT
taskset -c 0 "$@"
