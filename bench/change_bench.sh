#!/usr/bin/env bash
# Change-detection benchmark: simulated pairs with --changes many, aligned by `vlma align`,
# changes by `vlma changes` (M3C2) and by the plain nearest-neighbour C2C baseline at the
# M3C2 run's median LoD95, both scored by change_score against scenario.json.
# Per run it prints change_score's table (recall, precision, median depth error, every miss
# and false change by kind) and the stage times and peak RSS of `vlma changes`.
#
# usage: bench/change_bench.sh [BUILD_DIR] [OUT_DIR]
#   SCENES="lab bridge" SEEDS="1 2 3" DURATION=60 (seconds per session)
# Run it under `nice -n 10` on a shared machine.
set -euo pipefail
BUILD=${1:-build}
OUT=${2:-/tmp/change_bench}
SCENES=${SCENES:-"lab bridge"}
SEEDS=${SEEDS:-"1 2 3"}
DURATION=${DURATION:-60}
BIN=$BUILD/bin
mkdir -p "$OUT"
for scene in $SCENES; do
  for seed in $SEEDS; do
    run=$OUT/${scene}_s${seed}
    if [ ! -f "$run/sim/scenario.json" ]; then
      rm -rf "$run/sim"
      "$BIN/vlma-sim" --scene "$scene" --seed "$seed" --sessions 2 --duration "$DURATION" --changes many \
        --out "$run/sim" --quiet > "$run.sim.log" 2>&1
    fi
    if [ ! -f "$run/align/aligned_trajectory.tum" ]; then
      "$BIN/vlma" align --reference "$run/sim/session_0" --target "$run/sim/session_1" --out "$run/align" --quiet \
        > "$run.align.log" 2>&1 || { echo "$scene seed $seed: alignment failed (see $run.align.log)"; continue; }
    fi
    /usr/bin/time -v "$BIN/vlma" changes --reference "$run/sim/session_0" --target "$run/sim/session_1" \
      --alignment "$run/align" --out "$run/m3c2" --quiet > "$run.m3c2.log" 2> "$run.m3c2.time"
    /usr/bin/time -v "$BIN/vlma" changes --method c2c --reference "$run/sim/session_0" --target "$run/sim/session_1" \
      --alignment "$run/align" --out "$run/c2c" --quiet --no-images > "$run.c2c.log" 2> "$run.c2c.time"
    echo "=== $scene seed $seed"
    grep -E "^(load|index|core_points|m3c2|open_gains|cluster) " "$run.m3c2.log" | tr '\n' ' '
    echo
    grep -E "^m3c2: " "$run.m3c2.log" || true
    echo "vlma changes (m3c2): wall $(grep 'Elapsed (wall' "$run.m3c2.time" | awk '{print $NF}'), peak RSS $(grep 'Maximum resident' "$run.m3c2.time" | awk '{print $NF}') kB"
    "$BIN/change_score" --sim "$run/sim" --changes "$run/m3c2/changes.json" --label m3c2 \
      --changes "$run/c2c/changes.json" --label c2c --out "$run/score.json"
  done
done
