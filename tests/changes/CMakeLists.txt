vlma_add_test(NAME changes_test
  SOURCES changes_test.cpp timeline_test.cpp
  LIBS vlma_changes vlma_sim vlma_align vlma_io vlma_core)
target_include_directories(changes_test PRIVATE ${PROJECT_SOURCE_DIR})
