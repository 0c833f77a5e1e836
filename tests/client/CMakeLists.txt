# The network-free parts of the vlma client: upload archive passes (over server/tar.h),
# checksums, argument parsing, tables. A few tests also run the built vlma binary
# ($VLMA_BIN_DIR) for its usage exit codes.
vlma_add_test(NAME client_test
  SOURCES client_test.cpp
  LIBS vlma_client_util vlma_core)
add_dependencies(client_test vlma)
