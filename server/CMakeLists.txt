find_package(OpenSSL REQUIRED)
# vlma_transport: the gRPC server set-up, the generic REST gateway over the HTTP server
# (cpp-httplib), /healthz, /metrics and the metrics registry. The service logic (engine,
# storage) lives in other targets and is handed in as a grpc::Service.
find_package(gRPC CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
# Debian's cpp-httplib is a compiled library: its Cflags (OpenSSL/zlib/brotli defines)
# change class layouts, so always take them from pkg-config. GLOBAL: tests use it too.
pkg_check_modules(CPPHTTPLIB REQUIRED IMPORTED_TARGET GLOBAL cpp-httplib)

add_library(vlma_transport
  http_policy.cpp
  http_server.cpp
  metrics.cpp
  status_map.cpp
  rest_fields.cpp
  rest_gateway.cpp
  rest_routes.cpp
  rest_stream.cpp
  transport.cpp)
target_include_directories(vlma_transport PUBLIC ${PROJECT_SOURCE_DIR})
# httplib is PUBLIC: transport.h hands an httplib::Server to route hooks, and its class
# layout depends on the Cflags.
target_link_libraries(vlma_transport
  PUBLIC vlma_core vlma_proto gRPC::grpc++ PkgConfig::CPPHTTPLIB
  PRIVATE gRPC::grpc++_reflection OpenSSL::SSL OpenSSL::Crypto)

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
add_library(vlma_service
  auth.cpp
  convert.cpp
  files.cpp
  jobs.cpp
  queries.cpp
  service.cpp
  service_access.cpp
  tar.cpp
  uploads.cpp)
target_include_directories(vlma_service PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vlma_service
  PUBLIC vlma_transport vlma_ingest vlma_storage vlma_align vlma_io vlma_core vlma_proto
  PRIVATE OpenSSL::Crypto ZLIB::ZLIB)

add_executable(vlma-server main.cpp)
target_link_libraries(vlma-server PRIVATE vlma_service)
# CLI11 (libcli11-dev) is header-only.
find_path(VLMA_CLI11_INCLUDE CLI/CLI.hpp REQUIRED)
target_include_directories(vlma-server SYSTEM PRIVATE ${VLMA_CLI11_INCLUDE})
