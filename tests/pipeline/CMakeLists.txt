vlma_add_test(NAME pipeline_test
  SOURCES pipeline_test.cpp
  LIBS vlma_align vlma_sim vlma_io vlma_core)
