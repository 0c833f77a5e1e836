# Change detection between aligned sessions (M3C2, visibility, clustering). Its own library
# so the alignment engine does not grow with it.
find_package(OpenMP REQUIRED)
file(GLOB VLMA_CHANGES_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(vlma_changes ${VLMA_CHANGES_SOURCES})
target_include_directories(vlma_changes PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vlma_changes PUBLIC vlma_align vlma_io vlma_core PRIVATE OpenMP::OpenMP_CXX)
