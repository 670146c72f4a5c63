#!/usr/bin/env bash
# Every test of the project: formatting and lints, unit and integration tests, and the hil-tests
# on a real kernel CAN bus (host vcan, or a User-Mode Linux guest where the kernel has no CAN;
# hil-tests/uml/setup.sh installs and caches what that needs). README.md names this command and
# .ci/run calls it. Its first step, scripts/install-test-deps.sh, installs what a fresh machine
# lacks (and nothing on the next run). Any failing step fails the whole run; nothing is skipped
# quietly. Each step prints its wall time, and the end a table of them (also after a failure).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

step_names=() step_secs=() step_now='' step_t0=0 run_t0=$SECONDS
end_step() { # the running step finished: print and record its time
  [ -n "$step_now" ] || return 0
  local took=$((SECONDS - step_t0))
  printf '=== done in %d s\n' "$took"
  step_names+=("$step_now") step_secs+=("$took") step_now=''
}
step() { end_step; step_now="$*" step_t0=$SECONDS; printf '\n=== %s\n' "$*"; }
fuzz_build_pid=''
report() { # on exit, success or not: the table of step times, then the verdict
  local rc=$? i
  # A failed test step leaves the fuzz build running beside it: stop it.
  # (setsid made it a process group of its own: cargo and rustc go with it.)
  if [ -n "$fuzz_build_pid" ]; then kill -- "-$fuzz_build_pid" 2>/dev/null || true; fi
  if [ "$rc" -ne 0 ] && [ -n "$step_now" ]; then
    step_names+=("$step_now (FAILED, exit $rc)") step_secs+=($((SECONDS - step_t0)))
  fi
  printf '\n=== step times\n'
  for i in "${!step_names[@]}"; do printf '%6d s  %s\n' "${step_secs[$i]}" "${step_names[$i]}"; done
  printf '%6d s  total\n' $((SECONDS - run_t0))
  if [ "$rc" -eq 0 ]; then printf '\n=== all tests passed\n'; else printf '\n=== FAILED (exit %d)\n' "$rc"; fi
  exit "$rc"
}
trap report EXIT

# A tree with no build yet (a fresh clone: CI) is built once from scratch, where incremental
# compilation only writes caches nobody reads: without them the workspace crates' test build
# took 191 s instead of 243 s (docs/hil.md, "How long CI takes"). A tree that has a build keeps
# cargo's default, so the next `cargo test` by hand does not rebuild everything; switching
# between the two settings rebuilds the workspace crates. CARGO_INCREMENTAL set by the caller
# wins.
if [ -z "${CARGO_INCREMENTAL:-}" ] && [ ! -e "${CARGO_TARGET_DIR:-target}/debug" ]; then
  export CARGO_INCREMENTAL=0
  echo "run-tests.sh: no build in ${CARGO_TARGET_DIR:-target} yet: building without incremental caches (CARGO_INCREMENTAL=0)"
fi

step "set-up: Debian packages, UML guest, cargo-fuzz, Python readers (scripts/install-test-deps.sh)"
bash scripts/install-test-deps.sh

step "cargo fmt --check"
cargo fmt --check
cargo fmt --check --manifest-path fuzz/Cargo.toml

step "cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings

step "unit and integration tests of every crate (cargo test --workspace)"
cargo test --workspace --no-run
# The fuzz build (its own workspace and target folder) runs beside the tests: they keep one
# CPU of two busy for about a third of their time, and it compiles mostly one crate at a time.
# Its output is shown in the fuzz step; a failed build fails that step.
fuzz_build_log=$(mktemp "${TMPDIR:-/tmp}/pmc-fuzz-build.XXXXXX")
PMC_FUZZ_STEP=build setsid bash fuzz/run.sh >"$fuzz_build_log" 2>&1 &
fuzz_build_pid=$!
cargo test --workspace

step "fuzz targets: table reader, CAN decoder, config loaders (fuzz/run.sh, bounded time each)"
fuzz_build_rc=0
wait "$fuzz_build_pid" || fuzz_build_rc=$?
fuzz_build_pid=''
cat "$fuzz_build_log"
rm -f "$fuzz_build_log"
if [ "$fuzz_build_rc" -ne 0 ]; then
  echo "run-tests.sh: the fuzz build failed (exit $fuzz_build_rc)" >&2
  exit "$fuzz_build_rc"
fi
PMC_FUZZ_STEP=run bash fuzz/run.sh

step "hil-tests: the bus itself (candump/cansend on vcan)"
bash hil-tests/uml/selftest.sh

step "hil-tests: executor, drive simulator, planner's tables on a real kernel CAN bus"
bash hil-tests/run-hil.sh
end_step
