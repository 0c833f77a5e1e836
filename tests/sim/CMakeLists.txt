vlma_add_test(NAME sim_test
  SOURCES sim_test.cpp sim_cli_test.cpp
  LIBS vlma_sim vlma_io vlma_core ${OpenCV_LIBS})
target_include_directories(sim_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
add_dependencies(sim_test vlma-sim)
