vlma_add_test(NAME scancontext_test
  SOURCES scancontext_test.cpp
  LIBS vlma_align vlma_io vlma_core)
