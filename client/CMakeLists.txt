# vlma: the command-line client. Offline commands (align, evaluate) use the engine
# directly; remote commands (client/remote.h) talk to vlma-server over gRPC.
find_package(gRPC CONFIG REQUIRED)
find_package(OpenSSL REQUIRED)  # SHA-256 of uploads (libssl-dev, a dependency of libgrpc-dev)
find_package(ZLIB REQUIRED)     # CRC-32 of upload chunks
find_package(CLI11 CONFIG REQUIRED)  # command lines (libcli11-dev, header-only)

# The network-free parts of the remote commands (upload archive passes, checksums,
# argument parsing, tables, progress lines); tests/client links them too.
# The ustar writer is the server's (server/tar.h WriteTar). server/tar.cpp depends on
# vlma_core only; it is compiled in here rather than linking vlma_service, which would
# make the client build (and link) the whole server. A `vlma_tar` target, if the server
# side defines one, is used instead.
if(TARGET vlma_tar)
  set(VLMA_CLIENT_TAR_SOURCES)
else()
  set(VLMA_CLIENT_TAR_SOURCES ${PROJECT_SOURCE_DIR}/server/tar.cpp)
endif()
add_library(vlma_client_util STATIC
  bag_commands.cpp
  checksums.cpp
  format.cpp
  progress.cpp
  remote_args.cpp
  upload_archive.cpp
  ${VLMA_CLIENT_TAR_SOURCES})
target_include_directories(vlma_client_util PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vlma_client_util PUBLIC vlma_bag vlma_core CLI11::CLI11 PRIVATE OpenSSL::Crypto ZLIB::ZLIB)
if(TARGET vlma_tar)
  target_link_libraries(vlma_client_util PUBLIC vlma_tar)
endif()

add_executable(vlma main.cpp offline.cpp outputs.cpp remote.cpp)
target_include_directories(vlma PRIVATE ${PROJECT_SOURCE_DIR})
target_include_directories(vlma SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(vlma PRIVATE vlma_client_util vlma_proto gRPC::grpc++ vlma_align vlma_io vlma_core
  ${OpenCV_LIBS})
