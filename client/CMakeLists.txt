add_executable(vlma main.cpp offline.cpp outputs.cpp)
target_include_directories(vlma PRIVATE ${PROJECT_SOURCE_DIR})
target_include_directories(vlma SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(vlma PRIVATE vlma_align vlma_io vlma_core ${OpenCV_LIBS})
