#!/usr/bin/env bash
# The main job on an embedded default: set up, then simulate two inspection sessions of the
# bridge scene and show what was produced. Output goes to ${VLMA_DEMO_DIR:-build/demo}.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${VLMA_BUILD_DIR:-build}
OUT=${VLMA_DEMO_DIR:-$BUILD_DIR/demo}
DURATION=${VLMA_DEMO_DURATION:-40}
rm -rf "$OUT"
echo
echo "== simulating 2 sessions of the bridge scene (${DURATION} s each, second one walked in reverse)"
"$BUILD_DIR/bin/vlma-sim" --scene bridge --seed 42 --sessions 2 --duration "$DURATION" \
  --route same,reverse --drift 1 --changes some --out "$OUT/sim"
echo
for s in "$OUT"/sim/session_*; do
  n_img=$(find "$s/images" -type f | wc -l)
  n_scan=$(find "$s/scans" -type f | wc -l)
  size=$(du -sh "$s" | cut -f1)
  echo "$(basename "$s"): $n_scan scans, $n_img images, $(wc -l < "$s/trajectory.tum") trajectory lines, $size on disk"
  echo "  files: $(cd "$s" && ls | tr '\n' ' ')"
done
echo "scenario: $OUT/sim/scenario.json"
if [ -x "$BUILD_DIR/bin/vlma" ]; then
  echo
  echo "== aligning session_1 (target) to session_0 (reference)"
  set +e
  "$BUILD_DIR/bin/vlma" align --reference "$OUT/sim/session_0" --target "$OUT/sim/session_1" --out "$OUT/align"
  status=$?
  set -e
  if [ $status -eq 0 ]; then
    "$BUILD_DIR/bin/vlma" evaluate --reference "$OUT/sim/session_0" --target "$OUT/sim/session_1" --alignment "$OUT/align"
    echo "figure: $OUT/align/alignment.png"
  else
    echo "alignment ended with status $status"
  fi
fi
