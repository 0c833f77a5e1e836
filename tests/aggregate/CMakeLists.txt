# Keyframe selection, the scan cache, scan aggregation (eq. 4.4) and whole-session maps.
# The aggregate tests simulate a short lidar-only session with vlma_sim (ground truth).
vlma_add_test(NAME aggregate_test
  SOURCES keyframes_test.cpp aggregate_test.cpp
  LIBS vlma_align vlma_sim vlma_io vlma_core)
