# vlma_bag: ROS 1 bags (Debian's rosbag_storage + message headers, no ROS runtime), ROS 2
# MCAP and rosbag2 SQLite bags (small readers written here: no packaged library exists),
# and their import into sessions. A library of its own: only the tools that read bags link
# rosbag_storage, lz4, zstd and sqlite.
find_package(PkgConfig REQUIRED)
pkg_check_modules(LZ4 REQUIRED IMPORTED_TARGET liblz4)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
find_package(SQLite3 REQUIRED)
find_package(ZLIB REQUIRED)
find_package(yaml-cpp REQUIRED)
# rosbag/bag.h pulls in ROS 2's pluginlib and class_loader headers (Debian installs them
# under a folder of their own name).
set(VLMA_ROS_INCLUDES)
foreach(dir pluginlib class_loader rcpputils rcutils ament_index_cpp)
  if(EXISTS /usr/include/${dir})
    list(APPEND VLMA_ROS_INCLUDES /usr/include/${dir})
  endif()
endforeach()
find_library(ROSBAG_STORAGE_LIB rosbag_storage REQUIRED)
find_library(ROSCPP_SERIALIZATION_LIB roscpp_serialization REQUIRED)
find_library(ROSTIME_LIB rostime REQUIRED)
find_library(CPP_COMMON_LIB cpp_common REQUIRED)
find_library(CONSOLE_BRIDGE_LIB console_bridge REQUIRED)
find_library(BOOST_FILESYSTEM_LIB boost_filesystem REQUIRED)

# ROS 1's generated message headers use std::allocator<void>::rebind, gone in C++20.
set_source_files_properties(ros1_reader.cpp PROPERTIES COMPILE_OPTIONS "-std=c++17")
add_library(vlma_bag_readers STATIC cdr.cpp mcap.cpp ros2_readers.cpp ros1_reader.cpp open.cpp)
target_include_directories(vlma_bag_readers PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(vlma_bag_readers SYSTEM PRIVATE ${VLMA_ROS_INCLUDES})
target_link_libraries(vlma_bag_readers
  PUBLIC vlma_io vlma_core
  PRIVATE PkgConfig::LZ4 PkgConfig::ZSTD SQLite::SQLite3 ZLIB::ZLIB
          ${ROSBAG_STORAGE_LIB} ${ROSCPP_SERIALIZATION_LIB} ${ROSTIME_LIB} ${CPP_COMMON_LIB}
          ${CONSOLE_BRIDGE_LIB} ${BOOST_FILESYSTEM_LIB})

add_library(vlma_bag STATIC convert.cpp tf.cpp import_plan.cpp import.cpp)
target_include_directories(vlma_bag PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(vlma_bag SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(vlma_bag PUBLIC vlma_bag_readers vlma_io vlma_core PRIVATE opencv_core opencv_imgcodecs opencv_imgproc)
