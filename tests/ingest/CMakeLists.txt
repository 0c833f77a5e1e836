vlma_add_test(NAME ingest_test
  SOURCES ingest_test.cpp
  LIBS vlma_ingest vlma_sim vlma_storage vlma_align vlma_io vlma_core)
