# Bag import acceptance tests: bags written by python3-rosbag, @mcap/core +
# @foxglove/rosmsg2-serialization (npm, pinned, installed into the build tree on first use),
# and python's sqlite3; the simulated sessions are made once per build tree.
foreach(scenario ros1 ros2 bad upload)
  # vlma and vlma-sim must be built first (the bag tests run them).
  add_test(NAME BagImport.${scenario}
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/bag_import_test.py ${CMAKE_BINARY_DIR}/bin
            ${CMAKE_BINARY_DIR}/tests/bag_fixture ${scenario})
  set_tests_properties(BagImport.${scenario} PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 1200)
endforeach()

vlma_add_test(NAME bag_test
  SOURCES convert_test.cpp
  LIBS vlma_bag vlma_io vlma_core opencv_core opencv_imgcodecs)
target_include_directories(bag_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
