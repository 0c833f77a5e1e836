add_library(vlma_io
  trajectory.cpp
  pointcloud.cpp
  image.cpp
  yaml.cpp
  calibration.cpp
  session.cpp)
target_include_directories(vlma_io PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(vlma_io SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(vlma_io
  PUBLIC vlma_core
  PRIVATE opencv_core opencv_imgcodecs opencv_imgproc)
