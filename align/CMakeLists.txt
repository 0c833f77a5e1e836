# The alignment engine. One file pair per concern; every .cpp here belongs to vlma_align.
# PCL stays out of this library (it appears only in bench/ as the side-by-side baseline).
find_package(Ceres REQUIRED)
find_package(OpenMP REQUIRED)
file(GLOB VLMA_ALIGN_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(VLMA_ALIGN_SOURCES)
  add_library(vlma_align ${VLMA_ALIGN_SOURCES})
  target_include_directories(vlma_align PUBLIC ${PROJECT_SOURCE_DIR})
  target_include_directories(vlma_align SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  find_package(ZLIB REQUIRED)  # CRC-32 of serialized vocabularies
  target_link_libraries(vlma_align PUBLIC vlma_io vlma_core
    PRIVATE ${OpenCV_LIBS} Ceres::ceres OpenMP::OpenMP_CXX ZLIB::ZLIB)
endif()
add_subdirectory(changes)
