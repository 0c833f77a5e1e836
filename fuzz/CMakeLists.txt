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
find_package(OpenMP REQUIRED)

# vlma_add_fuzzer(NAME [SOURCES file...] [LIBS target...]): SOURCES are compiled into the
# target itself (the one file of a big library a parser lives in: the sanitizer build of
# the whole library is slow on 2 cores), LIBS linked.
function(vlma_add_fuzzer name)
  cmake_parse_arguments(PARSE_ARGV 1 arg "" "" "SOURCES;LIBS")
  set(corpus ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
  if(VLMA_FUZZ)
    set(target ${name}_fuzz)
    add_executable(${target} ${name}_fuzz.cpp ${arg_SOURCES})
    target_link_options(${target} PRIVATE -fsanitize=fuzzer)
    target_compile_options(${target} PRIVATE -fsanitize=fuzzer)
    set(test fuzz.${name})
    set(args -runs=0 ${corpus})
  else()
    set(target ${name}_replay)
    add_executable(${target} ${name}_fuzz.cpp replay_main.cpp ${arg_SOURCES})
    set(test fuzz_replay.${name})
    set(args ${corpus})
  endif()
  target_include_directories(${target} PRIVATE ${PROJECT_SOURCE_DIR})
  target_include_directories(${target} SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(${target} PRIVATE ${arg_LIBS})
  set_target_properties(${target} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fuzz)
  if(VLMA_BUILD_TESTS AND EXISTS ${corpus})
    add_test(NAME ${test} COMMAND ${target} ${args})
    set_tests_properties(${test} PROPERTIES TIMEOUT 120)
  endif()
endfunction()

# ROS bags (io/bag/)
vlma_add_fuzzer(mcap LIBS vlma_bag_readers)
vlma_add_fuzzer(cdr LIBS vlma_bag_readers)
vlma_add_fuzzer(ros1 LIBS vlma_bag_readers)
# session files (io/)
vlma_add_fuzzer(pcd LIBS vlma_io)
vlma_add_fuzzer(ply LIBS vlma_io)
vlma_add_fuzzer(kitti_bin LIBS vlma_io)
vlma_add_fuzzer(trajectory LIBS vlma_io)
vlma_add_fuzzer(calibration LIBS vlma_io)
vlma_add_fuzzer(image LIBS vlma_io)
# archive scan blobs and vocabularies
vlma_add_fuzzer(scan_codec SOURCES ${PROJECT_SOURCE_DIR}/storage/scan_codec.cpp LIBS vlma_io ZLIB::ZLIB)
vlma_add_fuzzer(vocabulary SOURCES ${PROJECT_SOURCE_DIR}/align/vocabulary.cpp ${PROJECT_SOURCE_DIR}/align/features.cpp
                LIBS vlma_io ${OpenCV_LIBS} ZLIB::ZLIB OpenMP::OpenMP_CXX)
# vlma-server: upload archives (the reader's own library once it has one) and REST requests
if(TARGET vlma_tar)
  vlma_add_fuzzer(tar LIBS vlma_tar)
else()
  vlma_add_fuzzer(tar SOURCES ${PROJECT_SOURCE_DIR}/server/tar.cpp LIBS vlma_core)
endif()
vlma_add_fuzzer(rest_json SOURCES ${PROJECT_SOURCE_DIR}/server/rest_fields.cpp ${PROJECT_SOURCE_DIR}/server/rest_routes.cpp
                ${PROJECT_SOURCE_DIR}/server/rest_stream.cpp ${PROJECT_SOURCE_DIR}/server/status_map.cpp
                ${PROJECT_SOURCE_DIR}/server/metrics.cpp
                LIBS vlma_proto vlma_core)
