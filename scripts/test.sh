#!/usr/bin/env bash
# Sets up (scripts/setup.sh), then runs the whole test suite with ctest.
# Real-data tests need VLMA_REAL_DATA (a folder like ../shared/data/real); without it they
# skip with a message. Exit status = ctest's.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${VLMA_BUILD_DIR:-build}
if [ -n "${VLMA_REAL_DATA:-}" ]; then
  VLMA_REAL_DATA=$(cd "$VLMA_REAL_DATA" && pwd)
  export VLMA_REAL_DATA
  echo "[test] real data: $VLMA_REAL_DATA"
else
  echo "[test] VLMA_REAL_DATA unset: real-data tests will skip"
fi
cd "$BUILD_DIR"
ctest --output-on-failure -j "${VLMA_TEST_JOBS:-2}" --timeout 900 "$@"
