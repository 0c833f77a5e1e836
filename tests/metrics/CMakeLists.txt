# Evaluation metrics: density, point-to-point error, APE, aligned-target ATE. Synthetic data only.
vlma_add_test(NAME metrics_test
  SOURCES cloud_metrics_test.cpp trajectory_metrics_test.cpp
  LIBS vlma_align vlma_io vlma_core)
