find_package(OpenSSL REQUIRED)
# vlma_transport: the gRPC server set-up, the generic REST gateway over the HTTP server
# (cpp-httplib), /healthz, /metrics, the metrics registry and the embedded web page. The
# service logic (engine, storage) lives in other targets and is handed in as a grpc::Service.
find_package(gRPC CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
# Debian's cpp-httplib is a compiled library: its Cflags (OpenSSL/zlib/brotli defines)
# change class layouts, so always take them from pkg-config. GLOBAL: tests use it too.
pkg_check_modules(CPPHTTPLIB REQUIRED IMPORTED_TARGET GLOBAL cpp-httplib)

# The web page (web/) is compiled in: web_embed.cmake turns its files into a byte table.
file(GLOB_RECURSE VLMA_WEB_FILES CONFIGURE_DEPENDS RELATIVE ${PROJECT_SOURCE_DIR}/web ${PROJECT_SOURCE_DIR}/web/*)
list(SORT VLMA_WEB_FILES)
list(TRANSFORM VLMA_WEB_FILES PREPEND ${PROJECT_SOURCE_DIR}/web/ OUTPUT_VARIABLE VLMA_WEB_PATHS)
set(VLMA_WEB_CPP ${CMAKE_CURRENT_BINARY_DIR}/web_assets_data.cpp)
add_custom_command(OUTPUT ${VLMA_WEB_CPP}
  COMMAND ${CMAKE_COMMAND} -DWEB_DIR=${PROJECT_SOURCE_DIR}/web -DOUT=${VLMA_WEB_CPP}
          "-DFILES=${VLMA_WEB_FILES}" -P ${CMAKE_CURRENT_SOURCE_DIR}/web_embed.cmake
  DEPENDS ${VLMA_WEB_PATHS} ${CMAKE_CURRENT_SOURCE_DIR}/web_embed.cmake
  COMMENT "Embedding the web page (${PROJECT_SOURCE_DIR}/web)"
  VERBATIM)

find_package(ZLIB REQUIRED)
add_library(vlma_transport
  http_body.cpp
  http_policy.cpp
  http_server.cpp
  metrics.cpp
  status_map.cpp
  rest_fields.cpp
  rest_gateway.cpp
  rest_routes.cpp
  rest_stream.cpp
  transport.cpp
  web_assets.cpp
  ${VLMA_WEB_CPP})
target_include_directories(vlma_transport PUBLIC ${PROJECT_SOURCE_DIR})
# httplib is PUBLIC: transport.h hands an httplib::Server to route hooks, and its class
# layout depends on the Cflags.
target_link_libraries(vlma_transport
  PUBLIC vlma_core vlma_proto gRPC::grpc++ PkgConfig::CPPHTTPLIB
  PRIVATE gRPC::grpc++_reflection OpenSSL::SSL OpenSSL::Crypto ZLIB::ZLIB)

# vlma_ingest: engine glue of the archive (session -> archive rows, archive -> engine
# inputs, alignment against every placed session of an asset). No gRPC here.
find_package(OpenMP REQUIRED)
add_library(vlma_ingest ingest.cpp)
target_include_directories(vlma_ingest PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(vlma_ingest SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(vlma_ingest
  PUBLIC vlma_storage vlma_align vlma_io vlma_core
  PRIVATE ${OpenCV_LIBS} OpenMP::OpenMP_CXX)

# vlma_service: the AlignmentService implementation (assets, resumable uploads with the
# ustar reader, sessions, the alignment job pool, results / exports / queries) and
# vlma-server, the executable around it.
find_package(OpenSSL REQUIRED)
find_package(ZLIB REQUIRED)
# vlma_tar: the upload archive format (server/tar.h): the deterministic ustar writer (the
# vlma client links it too) and the reader on libarchive (Debian libarchive-dev).
find_package(LibArchive REQUIRED)
add_library(vlma_tar tar.cpp tar_reader.cpp files.cpp)  # files.cpp: durable writes, errno -> status
target_include_directories(vlma_tar PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vlma_tar PUBLIC vlma_core PRIVATE LibArchive::LibArchive)

add_library(vlma_service
  auth.cpp
  change_flow.cpp
  convert.cpp
  jobs.cpp
  map_tiles.cpp
  queries.cpp
  service.cpp
  service_access.cpp
  service_changes.cpp
  service_web.cpp
  uploads.cpp)
target_include_directories(vlma_service PUBLIC ${PROJECT_SOURCE_DIR})
set_source_files_properties(service_web.cpp PROPERTIES COMPILE_DEFINITIONS VLMA_VERSION="${PROJECT_VERSION}")
target_link_libraries(vlma_service
  PUBLIC vlma_transport vlma_ingest vlma_storage vlma_changes vlma_tar vlma_align vlma_io vlma_core vlma_proto
  PRIVATE OpenSSL::Crypto ZLIB::ZLIB)

add_executable(vlma-server main.cpp)
target_link_libraries(vlma-server PRIVATE vlma_service)
# CLI11 (libcli11-dev) is header-only.
find_path(VLMA_CLI11_INCLUDE CLI/CLI.hpp REQUIRED)
target_include_directories(vlma-server SYSTEM PRIVATE ${VLMA_CLI11_INCLUDE})
