add_library(vlma_core status.cpp se3.cpp camera.cpp)
target_include_directories(vlma_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vlma_core PUBLIC Eigen3::Eigen Threads::Threads)
