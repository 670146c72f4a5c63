#!/usr/bin/env bash
# Builds the cargo-fuzz targets of fuzz/ and runs each for a bounded time; fails on a crash, a
# failed assertion, a leak-free timeout or an out-of-memory (libFuzzer's exit status), and on a
# build failure. run-tests.sh calls it as its own step; docs/bad-input.md ("Fuzzing") explains
# the targets and shows the last measured numbers.
#
# Stable Rust only: RUSTC_BOOTSTRAP=1 lets cargo-fuzz pass its -Z flags to a stable compiler,
# and `--sanitizer none` skips AddressSanitizer (whose runtime a stable toolchain lacks; the
# targets are safe Rust, so ASan would add little). `-a` keeps debug assertions and overflow
# checks on, so an integer overflow is a crash as in a debug build.
#
# Environment: PMC_FUZZ_STEP (build, run or all, the default: run-tests.sh builds beside the
# unit tests, then runs; `run` still calls cargo fuzz, which rebuilds what is stale),
# PMC_FUZZ_SECONDS (per target, default 25), PMC_FUZZ_TARGETS (default: all),
# PMC_FUZZ_JOBS (targets at once, default the CPU count),
# PMC_FUZZ_TARGET_DIR (default fuzz/target). The corpus grows in fuzz/corpus/<target> (not
# committed), seeded from fuzz/seeds/<target>; a crash leaves its input in fuzz/artifacts/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

seconds=${PMC_FUZZ_SECONDS:-25}
targets=(${PMC_FUZZ_TARGETS:-table_decode can_decode config_pmc config_cell})
target_dir=${PMC_FUZZ_TARGET_DIR:-$PWD/target}
export RUSTC_BOOTSTRAP=1
flags=(--sanitizer none -a --target-dir "$target_dir")

if ! command -v cargo-fuzz >/dev/null; then
  echo "fuzz/run.sh: cargo-fuzz is not installed (cargo install --locked cargo-fuzz; ./run-tests.sh installs it: scripts/install-test-deps.sh)" >&2
  exit 1
fi

fuzz_step=${PMC_FUZZ_STEP:-all}
case "$fuzz_step" in
  build | run | all) ;;
  *) echo "fuzz/run.sh: PMC_FUZZ_STEP must be build, run or all, not '$fuzz_step'" >&2; exit 1 ;;
esac
t0=$(date +%s)
cargo fuzz build "${flags[@]}"
t1=$(date +%s)
echo "fuzz/run.sh: built ${#targets[@]} targets in $((t1 - t0)) s"
[ "$fuzz_step" != build ] || exit 0

# The targets run side by side, PMC_FUZZ_JOBS at a time (default: the machine's CPUs), each
# still for its own PMC_FUZZ_SECONDS: the same fuzzing per target in less wall time.
jobs=${PMC_FUZZ_JOBS:-$(nproc)}
[[ "$jobs" =~ ^[0-9]+$ && "$jobs" -gt 0 ]] || { echo "fuzz/run.sh: PMC_FUZZ_JOBS must be a positive number, not '$jobs'" >&2; exit 1; }
logs=() pids=()
run_one() { # run_one TARGET LOG: one bounded libFuzzer run, its output in LOG
  cargo fuzz run "${flags[@]}" "$1" "corpus/$1" "seeds/$1" -- \
    -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
    -artifact_prefix="artifacts/$1/" >"$2" 2>&1
}
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "artifacts/$t"
done
failed=0
summary=()
for ((i = 0; i < ${#targets[@]}; i += jobs)); do
  batch=("${targets[@]:i:jobs}")
  pids=() logs=()
  for t in "${batch[@]}"; do
    log=$(mktemp "${TMPDIR:-/tmp}/pmc-fuzz-$t.XXXXXX")
    echo "=== fuzz $t for $seconds s"
    run_one "$t" "$log" &
    pids+=("$!") logs+=("$log")
  done
  for k in "${!batch[@]}"; do
    t=${batch[$k]} log=${logs[$k]}
    status=0
    wait "${pids[$k]}" || status=$?
    stat() { sed -n "s/^stat::$1: *//p" "$log" | tail -1; }
    execs=$(stat number_of_executed_units)
    rate=$(stat average_exec_per_sec)
    echo "--- $t"
    grep -E '^(#[0-9]+ +DONE|==[0-9]+==|thread .* panicked|SUMMARY)' "$log" || true
    if [ "$status" -ne 0 ]; then
      tail -n 40 "$log" >&2
      echo "fuzz/run.sh: target $t failed (exit $status); input in fuzz/artifacts/$t/" >&2
      failed=1
    elif [ -z "$execs" ]; then
      tail -n 20 "$log" >&2
      echo "fuzz/run.sh: target $t printed no final stats" >&2
      failed=1
    else
      summary+=("$(printf '%-14s %10s execs %8s execs/s  corpus %s files' "$t" "$execs" "$rate" "$(ls "corpus/$t" | wc -l)")")
    fi
    rm -f "$log"
  done
done
[ "$failed" -eq 0 ] || exit 1
t2=$(date +%s)
echo "=== fuzz summary (build $((t1 - t0)) s, runs $((t2 - t1)) s, total $((t2 - t0)) s)"
printf '%s\n' "${summary[@]}"
