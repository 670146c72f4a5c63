#!/usr/bin/env bash
# Runs a command beside a loop that stops every `pmc executor` process for STOP seconds every
# EVERY seconds (SIGSTOP, SIGCONT): a master that stalls, made on purpose. Run it where the bus
# is, i.e. through run.sh, so that the stops land inside the guest:
#
#   PMC_BIN=$PWD/target/debug/pmc hil-tests/uml/run.sh hil-tests/uml/stall.sh 2 0.1 \
#     target/debug/deps/hil_replay-HASH --ignored --test-threads=1 --nocapture replay_of_the_1_hz
#
# With 2 and 0.1 every 1 Hz twin replay ended on a following-error EMCY 0x8611 (13-50 deadline
# misses), and the test said NOT JUDGED (docs/hil.md, hil_replay). A 25 ms stop every 3 s gave
# 37-49 misses and hundreds of duplicate TPDOs: UML stretches short stops. Exit status: the
# command's.
set -uo pipefail
(($# >= 3)) || {
  echo "usage: $0 EVERY-S STOP-S COMMAND [ARG...]" >&2
  exit 2
}
every=$1 stop=$2
shift 2
(
  while :; do
    sleep "$every"
    for p in $(pgrep -f "pmc executor"); do
      kill -STOP "$p" 2>/dev/null
      sleep "$stop"
      kill -CONT "$p" 2>/dev/null
    done
  done
) &
staller=$!
trap 'kill "$staller" 2>/dev/null' EXIT
"$@"
