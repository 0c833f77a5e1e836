# The session archive (SQLite) and the compact scan codec. SQLite and zlib stay private:
# no public header of this library mentions them.
find_package(SQLite3 REQUIRED)
find_package(ZLIB REQUIRED)
file(GLOB VLMA_STORAGE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(vlma_storage ${VLMA_STORAGE_SOURCES})
target_include_directories(vlma_storage PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vlma_storage
  PUBLIC vlma_changes vlma_align vlma_io vlma_core
  PRIVATE SQLite::SQLite3 ZLIB::ZLIB)
