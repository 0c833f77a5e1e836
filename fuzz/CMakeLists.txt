# libFuzzer targets (clang only): cmake -DVLMA_FUZZ=ON -DCMAKE_CXX_COMPILER=clang++ ...
# Every source is then built with ASan + UBSan (see the top-level CMakeLists.txt); each
# target is fuzz/<name>_fuzz.cpp, and its corpus fuzz/corpus/<name>/ is replayed by ctest
# (fuzz.<name>), so a crash found once stays fixed.
if(NOT VLMA_FUZZ)
  return()
endif()
if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "VLMA_FUZZ needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++")
endif()

function(vlma_add_fuzzer name)
  add_executable(${name}_fuzz ${name}_fuzz.cpp)
  target_link_libraries(${name}_fuzz PRIVATE ${ARGN})
  target_link_options(${name}_fuzz PRIVATE -fsanitize=fuzzer)
  target_compile_options(${name}_fuzz PRIVATE -fsanitize=fuzzer)
  set_target_properties(${name}_fuzz PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fuzz)
  if(VLMA_BUILD_TESTS AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
    add_test(NAME fuzz.${name} COMMAND ${name}_fuzz -runs=0 ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
  endif()
endfunction()

vlma_add_fuzzer(mcap vlma_bag_readers)
vlma_add_fuzzer(cdr vlma_bag_readers)
vlma_add_fuzzer(ros1 vlma_bag_readers)
