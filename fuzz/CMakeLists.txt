# Fuzz targets: fuzz/<name>_fuzz.cpp defines LLVMFuzzerTestOneInput for one parser of
# untrusted bytes; its corpus (minimised with -merge=1) is fuzz/corpus/<name>/.
#  - cmake -DVLMA_FUZZ=ON -DCMAKE_CXX_COMPILER=clang++ ...: libFuzzer executables
#    build/fuzz/<name>_fuzz, every source with ASan + UBSan (top-level CMakeLists.txt);
#    ctest fuzz.<name> replays the corpus through them.
#  - any other build with tests (gcc in CI): build/fuzz/<name>_replay, the same target
#    with a plain main() (replay_main.cpp) that feeds it every corpus file once; ctest
#    fuzz_replay.<name>. So an input that once crashed stays fixed without clang.
if(VLMA_FUZZ AND NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "VLMA_FUZZ needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++")
endif()
if(NOT VLMA_FUZZ AND NOT VLMA_BUILD_TESTS)
  return()
endif()

find_package(ZLIB REQUIRED)

function(vlma_add_fuzzer name)
  set(corpus ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
  if(VLMA_FUZZ)
    set(target ${name}_fuzz)
    add_executable(${target} ${name}_fuzz.cpp)
    target_link_options(${target} PRIVATE -fsanitize=fuzzer)
    target_compile_options(${target} PRIVATE -fsanitize=fuzzer)
    set(test fuzz.${name})
    set(args -runs=0 ${corpus})
  else()
    set(target ${name}_replay)
    add_executable(${target} ${name}_fuzz.cpp replay_main.cpp)
    set(test fuzz_replay.${name})
    set(args ${corpus})
  endif()
  target_include_directories(${target} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(${target} PRIVATE ${ARGN})
  set_target_properties(${target} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fuzz)
  if(VLMA_BUILD_TESTS AND EXISTS ${corpus})
    add_test(NAME ${test} COMMAND ${target} ${args})
    set_tests_properties(${test} PROPERTIES TIMEOUT 120)
  endif()
endfunction()

# ROS bags (io/bag/)
vlma_add_fuzzer(mcap vlma_bag_readers)
vlma_add_fuzzer(cdr vlma_bag_readers)
vlma_add_fuzzer(ros1 vlma_bag_readers)
# session files (io/)
vlma_add_fuzzer(pcd vlma_io)
vlma_add_fuzzer(ply vlma_io)
vlma_add_fuzzer(kitti_bin vlma_io)
vlma_add_fuzzer(trajectory vlma_io)
vlma_add_fuzzer(calibration vlma_io)
vlma_add_fuzzer(image vlma_io)
# archive blobs and vocabularies
vlma_add_fuzzer(scan_codec vlma_storage ZLIB::ZLIB)
vlma_add_fuzzer(vocabulary vlma_align ZLIB::ZLIB)
# vlma-server: upload archives and REST requests
vlma_add_fuzzer(tar vlma_service)
vlma_add_fuzzer(rest_json vlma_transport vlma_proto)
