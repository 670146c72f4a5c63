#!/bin/bash
# scripts/twin-replays.sh [OUT] - the replays on drive-sim's twin behind docs/results.md,
# "drive-sim's twin": plans the tables, writes the cells and robot files they need into OUT
# (default target/twin-replays), runs each replay (through hil-tests/uml/run.sh where this
# kernel has no CAN) and leaves OUT/NAME.json and OUT/plot-NAME/ per replay.
#
#   cargo build && scripts/twin-replays.sh
#
# Cells: the shipped one with the hil-tests' allowances for a loaded guest (3 s heartbeat
# watches both ways, 50 missed TPDOs, 1000 failed or skipped periods) at 10 ms (cell10) or at
# 2 ms with a peak torque of 10 N m and 2000 rad/s claimed (cell2-strong, so that the executor
# takes the unscheduled 3 Hz table; the drives are then told they can do 5 N m).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=$(realpath -m "${1:-target/twin-replays}")
PMC=$(realpath target/debug/pmc)
mkdir -p "$OUT"

cell() { # cell NAME KEY=VALUE...
	local name=$1 text
	shift
	text=$(cat rt-config/cell.toml)
	for kv in heartbeat-consumer-timeout-ms=3000 master-heartbeat-timeout-ms=3000 \
		missed-tpdo-limit=50 tx-fail-limit=1000 skipped-cycle-limit=1000 'interface="vcan0"' "$@"; do
		local k=${kv%%=*} v=${kv#*=}
		grep -q "^$k = " <<<"$text" || { echo "cell.toml has no key $k" >&2; exit 1; }
		text=$(sed "s|^$k = .*|$k = $v|" <<<"$text")
	done
	printf '%s\n' "$text" >"$OUT/$name.toml"
}
cell cell10 period-us=10000
cell cell2-strong period-us=2000 peak-torque-nm=10.0 speed-limit-rad-s=2000.0
for m in 0.5 2.0; do
	grep -q '^mass-kg = 0.0$' rt-config/pmc.toml || { echo "rt-config/pmc.toml's payload changed" >&2; exit 1; }
	sed "s|^mass-kg = 0.0$|mass-kg = $m|" rt-config/pmc.toml >"$OUT/payload$m.toml"
done
"$PMC" plan --freq 1 --method none --out "$OUT/none1.pmct" >/dev/null
"$PMC" plan --freq 3 --method none --out "$OUT/none3.pmct" >/dev/null
"$PMC" plan --freq 3 --method optimal --out "$OUT/opt3.pmct" >/dev/null
"$PMC" plan --freq 3 --method smooth --out "$OUT/smooth3.pmct" >/dev/null

cat >"$OUT/run.sh" <<EOF
#!/bin/sh
cd "$PWD"
r() { name=\$1; shift; "$PMC" replay "\$@" --iface vcan0 --json --plot "$OUT/plot-\$name" > "$OUT/\$name.json" 2> "$OUT/\$name.err"; echo "\$name: exit \$?"; }
r plain1 "$OUT/none1.pmct" --cycles 3 --cell "$OUT/cell10.toml"
r payload05 "$OUT/none1.pmct" --cycles 3 --cell "$OUT/cell10.toml" --twin-robot "$OUT/payload0.5.toml"
r payload2 "$OUT/none1.pmct" --cycles 3 --cell "$OUT/cell10.toml" --twin-robot "$OUT/payload2.0.toml"
r ideal1 "$OUT/none1.pmct" --cycles 3 --cell "$OUT/cell10.toml" --plant ideal
r sat3 "$OUT/none3.pmct" --cycles 6 --cell "$OUT/cell2-strong.toml" --drive-peak-torque-nm 5
r strong3 "$OUT/none3.pmct" --cycles 6 --cell "$OUT/cell2-strong.toml"
r smooth3 "$OUT/smooth3.pmct" --cycles 6 --cell "$OUT/cell2-strong.toml" --drive-peak-torque-nm 5
r opt3 "$OUT/opt3.pmct" --cycles 6 --cell "$OUT/cell2-strong.toml" --drive-peak-torque-nm 5
EOF
chmod +x "$OUT/run.sh"
PMC_UML_PRIVATE_TMP=0 hil-tests/uml/run.sh "$OUT/run.sh"
echo "results in $OUT/*.json, pictures in $OUT/plot-*/"
