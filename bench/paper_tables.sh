#!/usr/bin/env bash
# The paper's comparison, reproduced on simulated sessions (issue 3, item 4).
#
#   bench/paper_tables.sh [--out DIR] [--duration S | --quick] [--seed N] [--scenes lab,bridge]
#                         [--threads N] [--repeat N]
#
# Per scene (lab ~ the paper's SL1-3, bridge ~ CB1-3; seeds N and N+1, so the scenes get
# different world offsets) simulates 3 sessions (drift 1 %,
# changes some, default offsets 10-100 m / any yaw): session 0 is the reference; lab walks
# same, shifted, reverse; bridge same, same, partial. Each target (1, 2) is aligned to 0 with
# gicp, vma, lma, vlma-rigid, vlma and the ablations (vlma without ScanContext filter, without
# geometric verification, without both, without lidar retrieval), each `--no-map --quiet`,
# then `vlma evaluate` (maps on: ASD/AVD/P2P need them). registration_bench then runs PCL
# GICP vs vlma GICP on aggregates cut from the sessions (bench/dump_aggregate) around a true
# matching scan pair. bench/paper_tables.py collects everything into DIR/tables.md
# (DIR/summary.json raw); every run's outputs and logs stay in DIR.
#
# Binaries: ${VLMA_BUILD_DIR:-build}/bin/{vlma,vlma-sim,registration_bench,dump_aggregate}.
# Wall times are whatever the machine gave; on a shared machine they include contention.
set -euo pipefail

usage() {
  sed -n '4,5p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
}

SCRIPT_DIR=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO_DIR=$(cd "$SCRIPT_DIR/.." && pwd)
BIN="${VLMA_BUILD_DIR:-build}/bin"
OUT=paper_tables_out
DURATION=40
SEED=1
SCENES=lab,bridge
THREADS=2
REPEAT=5
ORIG_ARGS=("$@")

while [[ $# -gt 0 ]]; do
  case "$1" in
    --out) OUT=$2; shift 2 ;;
    --duration) DURATION=$2; shift 2 ;;
    --quick) DURATION=20; REPEAT=3; shift ;;
    --seed) SEED=$2; shift 2 ;;
    --scenes) SCENES=$2; shift 2 ;;
    --threads) THREADS=$2; shift 2 ;;
    --repeat) REPEAT=$2; shift 2 ;;
    -h|--help) usage ;;
    *) echo "paper_tables.sh: unknown argument $1" >&2; usage ;;
  esac
done

for b in vlma vlma-sim registration_bench dump_aggregate; do
  if [[ ! -x "$BIN/$b" ]]; then
    echo "paper_tables.sh: $BIN/$b missing; build it (VLMA_BUILD_DIR=$BIN/..):" >&2
    echo "  ninja -C ${VLMA_BUILD_DIR:-build} vlma vlma-sim registration_bench dump_aggregate" >&2
    exit 2
  fi
done
BIN=$(cd "$BIN" && pwd)
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
# Shared 2-core machine: idle OpenMP threads must not spin.
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-passive}

now() { date +%s.%N; }
elapsed() { python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.2f}')" "$1" "$2"; }

COMMIT=$(git -C "$REPO_DIR" rev-parse HEAD 2>/dev/null || echo unknown)
DIRTY=$(git -C "$REPO_DIR" status --porcelain 2>/dev/null | grep -c . || true)
{
  printf 'command: %q' "$0"
  printf ' %q' "${ORIG_ARGS[@]+"${ORIG_ARGS[@]}"}"
  printf '\n'
  echo "binaries: $BIN (vlma built $(date -u -r "$BIN/vlma" +%Y-%m-%dT%H:%M:%SZ))"
  echo "commit: $COMMIT ($DIRTY uncommitted changes in the tree)"
  echo "date: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "host: $(nproc) cores, load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "settings: duration $DURATION s, seed $SEED (bridge $((SEED + 1))), scenes $SCENES, align threads $THREADS," \
       "registration repeat $REPEAT, OMP_WAIT_POLICY=$OMP_WAIT_POLICY"
} | tee "$OUT/command.txt"

# name|flags (run directory name, vlma align flags)
RUNS=(
  "gicp|--method gicp"
  "vma|--method vma"
  "lma|--method lma"
  "vlma-rigid|--method vlma-rigid"
  "vlma|--method vlma"
  "vlma_no-sc|--method vlma --no-scancontext"
  "vlma_no-verify|--method vlma --no-verify"
  "vlma_no-sc_no-verify|--method vlma --no-scancontext --no-verify"
  "vlma_no-lr|--method vlma --no-lidar-retrieval"
)

START=$(now)
IFS=',' read -r -a SCENE_LIST <<< "$SCENES"
for scene in "${SCENE_LIST[@]}"; do
  case "$scene" in
    lab) ROUTE=same,shifted,reverse; SCENE_SEED=$SEED ;;
    bridge) ROUTE=same,same,partial; SCENE_SEED=$((SEED + 1)) ;;
    *) echo "paper_tables.sh: unknown scene $scene (lab|bridge)" >&2; exit 2 ;;
  esac
  SDIR="$OUT/$scene"
  mkdir -p "$SDIR"
  echo "== $scene: simulating 3 sessions ($DURATION s, routes $ROUTE, seed $SCENE_SEED)"
  t0=$(now)
  "$BIN/vlma-sim" --scene "$scene" --seed "$SCENE_SEED" --sessions 3 --duration "$DURATION" \
    --route "$ROUTE" --drift 1 --changes some --quiet --out "$SDIR/sessions" > "$SDIR/sim.log" 2>&1
  echo "{\"wall_s\": $(elapsed "$t0" "$(now)"), \"route\": \"$ROUTE\", \"seed\": $SCENE_SEED}" > "$SDIR/sim_run.json"

  for target in 1 2; do
    REF="$SDIR/sessions/session_0"
    TGT="$SDIR/sessions/session_$target"
    # evaluate is deterministic in (sessions, aligned trajectory): a run whose aligned
    # trajectory is byte-identical to an earlier run's of this pair reuses its evaluation.
    declare -A EVALUATED=()
    for entry in "${RUNS[@]}"; do
      name=${entry%%|*}
      read -r -a flags <<< "${entry#*|}"
      RD="$SDIR/pair_0_$target/$name"
      mkdir -p "$RD"
      t0=$(now)
      rc=0
      "$BIN/vlma" align --reference "$REF" --target "$TGT" --out "$RD" "${flags[@]}" \
        --threads "$THREADS" --no-map --quiet > "$RD/align.log" 2>&1 || rc=$?
      align_s=$(elapsed "$t0" "$(now)")
      eval_rc=-1
      eval_s=0
      reused=""
      if [[ $rc -eq 0 ]]; then
        key=$(sha256sum < "$RD/aligned_trajectory.tum" | cut -d' ' -f1)
        if [[ -n "${EVALUATED[$key]:-}" ]]; then
          reused=${EVALUATED[$key]}
          cp "$SDIR/pair_0_$target/$reused/evaluation.json" "$SDIR/pair_0_$target/$reused/evaluate.log" "$RD/"
          eval_rc=0
        else
          t0=$(now)
          eval_rc=0
          "$BIN/vlma" evaluate --reference "$REF" --target "$TGT" --alignment "$RD" \
            > "$RD/evaluate.log" 2>&1 || eval_rc=$?
          eval_s=$(elapsed "$t0" "$(now)")
          if [[ $eval_rc -eq 0 ]]; then EVALUATED[$key]=$name; fi
        fi
      fi
      printf '{"name": "%s", "flags": "%s", "align_exit": %d, "align_wall_s": %s, "evaluate_exit": %d, "evaluate_wall_s": %s, "evaluation_reused_from": "%s"}\n' \
        "$name" "${entry#*|}" "$rc" "$align_s" "$eval_rc" "$eval_s" "$reused" > "$RD/run.json"
      echo "   $scene 0<-$target $(printf '%-22s' "$name") exit $rc, align ${align_s} s, evaluate ${eval_s} s${reused:+ (same trajectory as $reused: evaluation reused)}"
    done

    GD="$SDIR/registration_0_$target"
    mkdir -p "$GD"
    rc=0
    "$BIN/dump_aggregate" --reference "$REF" --target "$TGT" --out "$GD" > "$GD/dump.log" 2>&1 || rc=$?
    if [[ $rc -eq 0 ]]; then
      "$BIN/registration_bench" --source "$GD/source.ply" --target "$GD/target.ply" \
        --truth "$GD/T_target_source.txt" --guess-file "$GD/guess.txt" --voxel 0.15 \
        --repeat "$REPEAT" --label "$scene session 0 vs $target aggregates" --json "$GD/bench.json" \
        > "$GD/bench.log" 2>&1 || echo "   registration_bench failed (see $GD/bench.log)"
      echo "   $scene 0<-$target registration: $(grep speed-up "$GD/bench.log" || echo failed)"
    else
      echo "   dump_aggregate failed (see $GD/dump.log)"
    fi
  done
done
TOTAL_S=$(elapsed "$START" "$(now)")
echo "total wall time: $TOTAL_S s (load average at end: $(cut -d' ' -f1-3 /proc/loadavg))" | tee -a "$OUT/command.txt"

python3 "$SCRIPT_DIR/paper_tables.py" "$OUT"
echo "tables: $OUT/tables.md"
