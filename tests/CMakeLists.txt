# One test binary per module; each folder registers its own tests.
include(GoogleTest)

# vlma_add_test(NAME <name> SOURCES <files...> LIBS <libs...>)
function(vlma_add_test)
  cmake_parse_arguments(T "" "NAME" "SOURCES;LIBS" ${ARGN})
  add_executable(${T_NAME} ${T_SOURCES})
  target_link_libraries(${T_NAME} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main)
  set_target_properties(${T_NAME} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
  # tests/sim_cache.h: simulated sessions cached in the build tree, keyed by the options and
  # the contents of the simulator libraries linked into the test ('|'-separated).
  target_compile_definitions(${T_NAME} PRIVATE
    VLMA_TEST_DATA_DIR="${CMAKE_BINARY_DIR}/test-data"
    VLMA_SIM_LIBRARIES="$<TARGET_FILE:vlma_sim>|$<TARGET_FILE:vlma_io>|$<TARGET_FILE:vlma_core>")
  gtest_discover_tests(${T_NAME} DISCOVERY_TIMEOUT 60
    PROPERTIES ENVIRONMENT "VLMA_BIN_DIR=${CMAKE_BINARY_DIR}/bin")
endfunction()

file(GLOB test_dirs LIST_DIRECTORIES true ${CMAKE_CURRENT_SOURCE_DIR}/*)
foreach(dir ${test_dirs})
  if(IS_DIRECTORY ${dir} AND EXISTS ${dir}/CMakeLists.txt)
    add_subdirectory(${dir})
  endif()
endforeach()
