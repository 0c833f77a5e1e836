vlma_add_test(NAME pipeline_test
  SOURCES pipeline_test.cpp uncertainty_test.cpp
  LIBS vlma_align vlma_sim vlma_io vlma_core)
# uncertainty_test runs the built `vlma align` ($VLMA_BIN_DIR) for aligned_covariance.csv.
add_dependencies(pipeline_test vlma)
