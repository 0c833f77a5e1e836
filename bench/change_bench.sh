#!/usr/bin/env bash
# Change-detection acceptance benchmark: simulated pairs with --changes many, aligned by
# `vlma align`, changes by `vlma changes` (M3C2) and by the plain nearest-neighbour C2C
# baseline at the M3C2 run's median LoD95, both scored by change_score against scenario.json
# (geometric changes >= 3 cm deep or high and >= 15 cm across that both sessions observed;
# a detection matches within max(0.3 m, the change's radius)).
# Per run it prints change_score's table (recall, precision, median depth error, every miss
# and false change by kind) and the stage times and peak RSS of `vlma changes`; at the end
# the figures pooled over all runs, per method.
#
# usage: bench/change_bench.sh [BUILD_DIR] [OUT_DIR]
#   SCENES="lab bridge" SEEDS="2 3 4" DURATION=60 (seconds per session)
# Resumable: a run whose simulation, alignment, changes or score exist is not redone (delete
# OUT_DIR/<scene>_s<seed>/<step> to redo a step). Everything runs under `nice -n 10`.
set -euo pipefail
BUILD=${1:-build}
OUT=${2:-/tmp/change_bench}
SCENES=${SCENES:-"lab bridge"}
SEEDS=${SEEDS:-"2 3 4"}
DURATION=${DURATION:-60}
BIN=$(cd "$BUILD/bin" && pwd)
NICE="nice -n 10"
mkdir -p "$OUT"
for scene in $SCENES; do
  for seed in $SEEDS; do
    run=$OUT/${scene}_s${seed}
    mkdir -p "$run"
    if [ ! -f "$run/sim/scenario.json" ]; then
      rm -rf "$run/sim"
      $NICE "$BIN/vlma-sim" --scene "$scene" --seed "$seed" --sessions 2 --duration "$DURATION" --changes many \
        --out "$run/sim" --quiet > "$run.sim.log" 2>&1
    fi
    if [ ! -f "$run/align/aligned_trajectory.tum" ]; then
      $NICE "$BIN/vlma" align --reference "$run/sim/session_0" --target "$run/sim/session_1" --out "$run/align" --quiet \
        > "$run.align.log" 2>&1 || { echo "$scene seed $seed: alignment failed (see $run.align.log)"; continue; }
    fi
    if [ ! -f "$run/m3c2/changes.json" ]; then
      /usr/bin/time -v $NICE "$BIN/vlma" changes --reference "$run/sim/session_0" --target "$run/sim/session_1" \
        --alignment "$run/align" --out "$run/m3c2" --quiet > "$run.m3c2.log" 2> "$run.m3c2.time"
    fi
    if [ ! -f "$run/c2c/changes.json" ]; then
      # The baseline at the M3C2 run's median LoD95 (read from its log, not recomputed).
      thr=$(sed -n 's/.*median LoD95 \([0-9.]*\) m.*/\1/p' "$run.m3c2.log" | head -1)
      $NICE "$BIN/vlma" changes --method c2c --threshold "${thr:-0.01}" --reference "$run/sim/session_0" \
        --target "$run/sim/session_1" --alignment "$run/align" --out "$run/c2c" --quiet --no-images > "$run.c2c.log" 2>&1
    fi
    echo "=== $scene seed $seed (${DURATION} s sessions)"
    grep -E "^(load|index|core_points|m3c2|open_gains|cluster) " "$run.m3c2.log" | tr '\n' ' ' | tr -s ' '
    echo
    grep -E "^m3c2: " "$run.m3c2.log" || true
    echo "vlma changes (m3c2): wall $(grep 'Elapsed (wall' "$run.m3c2.time" | awk '{print $NF}'), user $(grep 'User time' "$run.m3c2.time" | awk '{print $NF}') s, peak RSS $(grep 'Maximum resident' "$run.m3c2.time" | awk '{print $NF}') kB"
    if [ ! -f "$run/score.json" ]; then
      "$BIN/change_score" --sim "$run/sim" --changes "$run/m3c2/changes.json" --label m3c2 \
        --changes "$run/c2c/changes.json" --label c2c --out "$run/score.json" > "$run.score.log"
    fi
    cat "$run.score.log"
  done
done
# Pooled over the runs: recall, precision, median |magnitude error|, misses and false changes by kind.
python3 - "$OUT" $SCENES -- $SEEDS <<'EOF'
import json, os, re, sys, statistics
out = sys.argv[1]; rest = sys.argv[2:]; cut = rest.index('--')
runs = [f"{s}_s{k}" for s in rest[:cut] for k in rest[cut + 1:]]
pool = {}
for r in runs:
    p = os.path.join(out, r, "score.json")
    if not os.path.exists(p): continue
    for m in json.load(open(p))["methods"]:
        q = pool.setdefault(m["label"], {"runs": 0, "scored": 0, "detected": 0, "det": 0, "false": 0, "err": [], "miss": {}, "fp": {}})
        q["runs"] += 1; q["scored"] += m["scored"]; q["detected"] += m["detected"]
        q["det"] += m["class_detections"]; q["false"] += m["false_detections"]; q["err"] += m["magnitude_errors_m"]
        for x in m["misses"]:
            k = " ".join(x.split()[1:3]); q["miss"][k] = q["miss"].get(k, 0) + 1
        for x in m["falses"]:
            k = x.split()[2] + (" (open)" if "(open)" in x else ""); q["fp"][k] = q["fp"].get(k, 0) + 1
print("=== pooled over", ", ".join(r for r in runs if os.path.exists(os.path.join(out, r, "score.json"))))
print("| method | runs | recall | precision | median depth error | misses by kind | false changes by kind |")
print("|---|---|---|---|---|---|---|")
for label, q in pool.items():
    rec = q["detected"] / q["scored"] if q["scored"] else float("nan")
    prec = 1 - q["false"] / q["det"] if q["det"] else float("nan")
    med = statistics.median(q["err"]) if q["err"] else float("nan")
    fmt = lambda d: ", ".join(f"{k} {v}" for k, v in sorted(d.items())) or "-"
    print(f"| {label} | {q['runs']} | {q['detected']}/{q['scored']} = {rec:.2f} | {q['det'] - q['false']}/{q['det']} = {prec:.2f} "
          f"| {1000 * med:.1f} mm ({len(q['err'])}) | {fmt(q['miss'])} | {fmt(q['fp'])} |")
EOF
