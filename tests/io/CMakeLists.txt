vlma_add_test(NAME io_test
  SOURCES
    trajectory_test.cpp
    pointcloud_test.cpp
    image_test.cpp
    yaml_test.cpp
    calibration_test.cpp
    session_test.cpp
    real_data_test.cpp
  LIBS vlma_io opencv_core)
# OpenCV only to check that cv::FileStorage reads the calibration files we write.
target_include_directories(io_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(io_test PRIVATE VLMA_IO_TEST_DATA="${CMAKE_CURRENT_SOURCE_DIR}/data")
