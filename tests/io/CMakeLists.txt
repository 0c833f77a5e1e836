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
# PCD against PCL's own reader and writer (the format's reference implementation). A binary
# of its own so PCL's headers stay out of io_test's build.
set(CMAKE_DISABLE_FIND_PACKAGE_VTK TRUE)
find_package(PCL 1.13 QUIET REQUIRED COMPONENTS common io)
vlma_add_test(NAME pcd_pcl_test
  SOURCES pcd_pcl_test.cpp
  LIBS vlma_io ${PCL_LIBRARIES})
target_include_directories(pcd_pcl_test SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(pcd_pcl_test PRIVATE ${PCL_DEFINITIONS})
