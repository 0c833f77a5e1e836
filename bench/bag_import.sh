#!/usr/bin/env bash
# Bag import throughput and peak memory on a large ROS 1 bag (issue 10): a simulated bridge
# session (8 s) written REPEAT times in a row as one bag by tests/bag/write_ros1_bag.py
# (Debian's python3-rosbag; raw rgb8 images, the Velodyne driver's cloud layout, lz4
# chunks; 24 repeats = 192 s, ~2.2 GB), then
#   vlma import bag BAG --out DIR     timed as a whole process (wall, CPU, peak RSS),
# side by side with `cat BAG > /dev/null` (the same bytes read, nothing converted) as the
# baseline. Not part of ctest.
#
# usage: bench/bag_import.sh [REPEAT (default 24)] [WORK_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
REPEAT=${1:-24}
DURATION=8
WORK=${2:-/tmp/vlma-bag-bench}
BIN=${VLMA_BUILD_DIR:-build}/bin
mkdir -p "$WORK"
if [ ! -f "$WORK/sim_${DURATION}/session_0/trajectory.tum" ]; then
  rm -rf "$WORK/sim_${DURATION}"
  "$BIN/vlma-sim" --scene bridge --seed 3 --sessions 1 --duration "$DURATION" --quiet --out "$WORK/sim_${DURATION}"
fi
BAG="$WORK/long_${DURATION}x${REPEAT}.bag"
if [ ! -f "$BAG" ]; then
  /usr/bin/python3 tests/bag/write_ros1_bag.py "$WORK/sim_${DURATION}/session_0" "$BAG.part" \
    --compression lz4 --encoding rgb8 --cloud extra --repeat "$REPEAT"
  mv "$BAG.part" "$BAG"
fi
BYTES=$(stat -c %s "$BAG")
echo "# bag: $BAG, $BYTES bytes; commit $(git rev-parse --short HEAD); $(nproc) cores; load $(cut -d' ' -f1-3 /proc/loadavg)"
for run in 1 2; do
  sync
  /usr/bin/time -f "%e %U %S %M" -o "$WORK/cat.time" cat "$BAG" > /dev/null
  rm -rf "$WORK/imported"
  /usr/bin/time -f "%e %U %S %M" -o "$WORK/import.time" "$BIN/vlma" import bag "$BAG" --out "$WORK/imported" --quiet \
    > "$WORK/import.log"
  read -r cw cu cs cm < "$WORK/cat.time"
  read -r iw iu is im < "$WORK/import.time"
  awk -v b="$BYTES" -v cw="$cw" -v iw="$iw" -v iu="$iu" -v is="$is" -v im="$im" -v run="$run" 'BEGIN {
    printf "run %d: import %.1f s wall (%.1f s CPU), %.1f MB/s, peak RSS %.0f MB; cat %.1f s, %.1f MB/s; import/cat time %.2fx\n",
      run, iw, iu + is, b / 1e6 / iw, im / 1024, cw, b / 1e6 / cw, iw / cw }'
done
head -3 "$WORK/import.log"
