# vlma: the command-line client. Offline commands (align, evaluate) use the engine
# directly; remote commands (client/remote.h) talk to vlma-server over gRPC.
find_package(gRPC CONFIG REQUIRED)
find_package(OpenSSL REQUIRED)  # SHA-256 of uploads (libssl-dev, a dependency of libgrpc-dev)
find_package(ZLIB REQUIRED)     # CRC-32 of upload chunks
find_package(CLI11 CONFIG REQUIRED)  # command lines (libcli11-dev, header-only)

# The network-free parts of the remote commands (upload archive passes, checksums,
# argument parsing, tables, progress lines); tests/client links them too.
# The tar writer is the server's (server/tar.h WriteTar, target vlma_tar: no gRPC).
add_library(vlma_client_util STATIC
  bag_commands.cpp
  checksums.cpp
  format.cpp
  progress.cpp
  remote_args.cpp
  upload_archive.cpp)
target_include_directories(vlma_client_util PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vlma_client_util PUBLIC vlma_bag vlma_tar vlma_core CLI11::CLI11
  PRIVATE OpenSSL::Crypto ZLIB::ZLIB)

find_package(jsoncpp CONFIG REQUIRED) # libjsoncpp-dev (changes.json)
add_executable(vlma main.cpp access_commands.cpp changes.cpp changes_remote.cpp change_outputs.cpp offline.cpp outputs.cpp remote.cpp remote_channel.cpp)
target_include_directories(vlma PRIVATE ${PROJECT_SOURCE_DIR})
target_include_directories(vlma SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(vlma PRIVATE vlma_client_util vlma_proto gRPC::grpc++ vlma_changes vlma_align vlma_io vlma_core
  ${OpenCV_LIBS} JsonCpp::JsonCpp)
