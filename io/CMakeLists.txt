add_library(vlma_io
  trajectory.cpp
  pointcloud.cpp
  image.cpp
  yaml_reader.cpp
  calibration.cpp
  session.cpp
  covariance.cpp)
target_include_directories(vlma_io PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(vlma_io SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
find_package(PkgConfig REQUIRED)
pkg_check_modules(LZF REQUIRED IMPORTED_TARGET liblzf)  # liblzf-dev: PCD binary_compressed
find_package(yaml-cpp REQUIRED)  # libyaml-cpp-dev: every YAML but OpenCV FileStorage files
target_link_libraries(vlma_io
  PUBLIC vlma_core
  PRIVATE opencv_core opencv_imgcodecs opencv_imgproc yaml-cpp PkgConfig::LZF)
add_subdirectory(bag)
