#!/usr/bin/env bash
# Speed and memory of `vlma align` on a simulated 120 s bridge pair (issue 3's speed point:
# <= 0.5 x the session duration in wall time on a 2-core machine, all stages included).
#
#   bench/align_speed.sh [--out DIR] [--duration S] [--runs N] [-- extra vlma align flags]
#
# Simulates the pair once (bridge, seed 8, routes same/shifted, 1 % drift, 10-100 m offsets;
# cached in DIR/sim), then aligns it N times (default 3) with /usr/bin/time, and prints wall,
# CPU and peak RSS per run, the median wall time as a fraction of the session duration, the
# per-stage timings of the last run and its ATE against the simulator's ground truth.
# Quote it next to the machine's load: wall time on shared cores is not a property of the code.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BIN=${VLMA_BIN:-$ROOT/build/bin}
OUT=/tmp/vlma_align_speed
DURATION=120
RUNS=3
EXTRA=()
while [[ $# -gt 0 ]]; do
  case $1 in
    --out) OUT=$2; shift 2 ;;
    --duration) DURATION=$2; shift 2 ;;
    --runs) RUNS=$2; shift 2 ;;
    --) shift; EXTRA=("$@"); break ;;
    -h|--help) sed -n 2,11p "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "align_speed.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
for b in vlma vlma-sim; do
  [[ -x $BIN/$b ]] || { echo "align_speed.sh: $BIN/$b not built (run scripts/setup.sh)" >&2; exit 2; }
done
SIM=$OUT/sim_${DURATION}s
if [[ ! -f $SIM/scenario.json ]]; then
  echo "simulating a ${DURATION} s bridge pair into $SIM ..."
  "$BIN/vlma-sim" --scene bridge --seed 8 --sessions 2 --duration "$DURATION" --route same,shifted --quiet --out "$SIM"
fi
echo "# vlma align, ${DURATION} s bridge pair, $(nproc) cores, load before: $(cut -d' ' -f1-3 /proc/loadavg)," \
     "commit $(git -C "$ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown)"
walls=()
for ((i = 1; i <= RUNS; ++i)); do
  rm -rf "$OUT/run"
  /usr/bin/time -f "%e %U %S %M" -o "$OUT/time.txt" \
    "$BIN/vlma" align --reference "$SIM/session_0" --target "$SIM/session_1" --out "$OUT/run" --quiet "${EXTRA[@]}" \
    > "$OUT/align.log" 2>&1 || { echo "run $i: vlma align failed:"; tail -5 "$OUT/align.log"; exit 1; }
  read -r wall user sys rss < "$OUT/time.txt"
  awk -v i="$i" -v w="$wall" -v u="$user" -v s="$sys" -v m="$rss" \
    'BEGIN { printf "run %d: wall %.1f s, cpu %.1f s (user %.1f + sys %.1f), peak RSS %.0f MB\n", i, w, u + s, u, s, m / 1024 }' 
  walls+=("$wall")
done
median=$(printf '%s\n' "${walls[@]}" | sort -g | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}')
awk -v w="$median" -v d="$DURATION" \
  'BEGIN { printf "median wall %.1f s = %.2f x the %s s session (target <= 0.50)\n", w, w / d, d }' 
echo "stages of the last run:"
grep -E '^(stage|reference|target|vocabulary|vpr|verify|lpr|register|filter|trajectory|method)' "$OUT/align.log" || true
"$BIN/vlma" evaluate --reference "$SIM/session_0" --target "$SIM/session_1" --alignment "$OUT/run" --no-maps \
  | grep -A1 '^ATE' || true
