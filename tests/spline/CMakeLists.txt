vlma_add_test(NAME spline_test
  SOURCES spline_test.cpp relative_filter_test.cpp support_test.cpp
  LIBS vlma_align vlma_core)
