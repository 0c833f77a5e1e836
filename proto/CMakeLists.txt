# vlma_proto: C++ code generated from proto/vlma/v1/vlma.proto (messages + gRPC service)
# and from google/api/{annotations,http}.proto (the google.api.http option the REST
# gateway reads at run time). protoc and grpc_cpp_plugin come from Debian
# (protobuf-compiler, protobuf-compiler-grpc); the google/api protos from
# golang-github-gogo-googleapis-dev (only those two files are used).
find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_program(VLMA_GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)

set(VLMA_GOOGLEAPIS_PROTO_DIR "/usr/share/gocode/src/github.com/gogo/googleapis"
    CACHE PATH "Folder holding google/api/annotations.proto and google/api/http.proto")
if(NOT EXISTS "${VLMA_GOOGLEAPIS_PROTO_DIR}/google/api/annotations.proto")
  message(FATAL_ERROR "google/api/annotations.proto not found under "
    "${VLMA_GOOGLEAPIS_PROTO_DIR} (apt-get install golang-github-gogo-googleapis-dev)")
endif()

set(gen_dir "${CMAKE_CURRENT_BINARY_DIR}/gen")
file(MAKE_DIRECTORY "${gen_dir}")
set(proto_path
  --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
  --proto_path=${VLMA_GOOGLEAPIS_PROTO_DIR}
  --proto_path=${Protobuf_INCLUDE_DIRS})

# google/api: messages only.
set(api_protos google/api/http.proto google/api/annotations.proto)
set(api_srcs)
foreach(p ${api_protos})
  string(REGEX REPLACE "\\.proto$" "" stem ${p})
  list(APPEND api_srcs "${gen_dir}/${stem}.pb.cc" "${gen_dir}/${stem}.pb.h")
  list(APPEND api_files "${VLMA_GOOGLEAPIS_PROTO_DIR}/${p}")
endforeach()
add_custom_command(
  OUTPUT ${api_srcs}
  COMMAND ${Protobuf_PROTOC_EXECUTABLE} ${proto_path} --cpp_out=${gen_dir} ${api_protos}
  DEPENDS ${api_files} ${Protobuf_PROTOC_EXECUTABLE}
  COMMENT "protoc google/api/{http,annotations}.proto"
  VERBATIM)

# vlma/v1: messages + gRPC service.
set(vlma_stem "${gen_dir}/vlma/v1/vlma")
set(vlma_srcs
  ${vlma_stem}.pb.cc ${vlma_stem}.pb.h ${vlma_stem}.grpc.pb.cc ${vlma_stem}.grpc.pb.h)
add_custom_command(
  OUTPUT ${vlma_srcs}
  COMMAND ${Protobuf_PROTOC_EXECUTABLE} ${proto_path}
    --cpp_out=${gen_dir} --grpc_out=${gen_dir}
    --plugin=protoc-gen-grpc=${VLMA_GRPC_CPP_PLUGIN}
    vlma/v1/vlma.proto
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/vlma/v1/vlma.proto ${api_files}
    ${Protobuf_PROTOC_EXECUTABLE} ${VLMA_GRPC_CPP_PLUGIN}
  COMMENT "protoc vlma/v1/vlma.proto (+ grpc)"
  VERBATIM)

add_library(vlma_proto ${api_srcs} ${vlma_srcs})
# The generated code builds clean under the project warnings (protobuf 3.21, gRPC 1.51);
# consumers see its headers as SYSTEM so their own warnings stay strict. Should a newer
# protoc emit warnings, add -Wno-<name> here, on this target only.
target_include_directories(vlma_proto SYSTEM PUBLIC "${gen_dir}")
target_link_libraries(vlma_proto PUBLIC protobuf::libprotobuf gRPC::grpc++)
