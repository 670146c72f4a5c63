#!/usr/bin/env bash
# Runs every hil-test on a real kernel CAN bus: builds the test binaries and `pmc` on the host,
# then runs them all in ONE boot of the bus environment (host vcan0/vcan1 where the kernel has
# them, otherwise the User-Mode Linux guest of hil-tests/uml/, see docs/hil.md).
#
# A hil-test is a `#[test] #[ignore = "needs a CAN bus ..."]` function in one of the test targets
# listed in HIL_TARGETS; here they run with `--ignored`, so on the bus they cannot be skipped.
# Each such test checks PMC_HIL_BUS and fails loudly if no bus is there. Exit status: non-zero
# if any test fails or the bus cannot be set up.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# Test targets (tests/<name>.rs or [[test]] entries of Cargo.toml) that hold hil-tests.
HIL_TARGETS=(${PMC_HIL_TARGETS:-hil_executor hil_drive_sim hil_faults hil_ipc_faults hil_replay hil_bad_frames hil_drive_config hil_operator_day hil_replay_scenario})

mapfile -t bins < <(
  cargo test --no-run --message-format=json $(printf -- '--test %s ' "${HIL_TARGETS[@]}") 2>/dev/null |
    python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("profile", {}).get("test") and m.get("executable"):
        print(m["executable"])
'
)
if [ "${#bins[@]}" -ne "${#HIL_TARGETS[@]}" ]; then
  echo "run-hil.sh: expected ${#HIL_TARGETS[@]} hil test binaries (${HIL_TARGETS[*]}), built ${#bins[@]}" >&2
  exit 1
fi

# The binaries find `pmc` through CARGO_BIN_EXE_pmc at compile time; tell them the absolute
# path of this build too, for tests that spawn it by name.
# Limits: each test binary PMC_HIL_BINARY_TIMEOUT seconds (default 300; the longest takes about
# 90 s), the whole guest that times the number of binaries plus a minute to boot and stop.
PER_BINARY_S="${PMC_HIL_BINARY_TIMEOUT:-300}"
[[ "$PER_BINARY_S" =~ ^[0-9]+$ && "$PER_BINARY_S" -gt 0 ]] || {
  echo "run-hil.sh: PMC_HIL_BINARY_TIMEOUT must be a positive number of seconds, not '$PER_BINARY_S'" >&2
  exit 1
}
export PMC_UML_TIMEOUT="${PMC_UML_TIMEOUT:-$((PER_BINARY_S * ${#bins[@]} + 60))}"

# The test build above builds `pmc` too (integration tests get CARGO_BIN_EXE_pmc), with the
# dev-dependencies' features; a separate `cargo build --bin pmc` would rebuild every crate whose
# features differ without them (2 min 45 s in CI) for the same program.
export PMC_BIN="${CARGO_TARGET_DIR:-$PWD/target}/debug/pmc"
if [ ! -x "$PMC_BIN" ]; then
  echo "run-hil.sh: the test build left no pmc at $PMC_BIN" >&2
  exit 1
fi
inner=$(mktemp "${TMPDIR:-/var/tmp}/pmc-hil.XXXXXX.sh")
trap 'rm -f "$inner"' EXIT
{
  echo 'set -u; status=0'
  echo 'echo "hil: bus ${PMC_HIL_BUS:-none}"'
  # Each binary under its own limit (timeout signals its whole process group: the test and
  # every executor, drive-sim or candump it started), so a hang fails that binary, names it,
  # and leaves the bus and the guest's time to the others.
  for b in "${bins[@]}"; do
    printf 'echo "=== %s"; timeout --kill-after=10 %d %q --ignored --test-threads=1; rc=$?\n' \
      "$(basename "$b")" "$PER_BINARY_S" "$b"
    printf 'if [ $rc -eq 124 ] || [ $rc -eq 137 ]; then echo "run-hil.sh: %s did not finish within %d s (PMC_HIL_BINARY_TIMEOUT), stopped" >&2; fi\n' \
      "$(basename "$b")" "$PER_BINARY_S"
    echo '[ $rc -eq 0 ] || status=1'
  done
  echo 'exit $status'
} >"$inner"
bash hil-tests/uml/run.sh bash "$inner"
