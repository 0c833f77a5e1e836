# The test opens archive files directly with SQLite too (old layouts, newer versions,
# damaged blobs), so it links SQLite itself.
find_package(SQLite3 REQUIRED)
vlma_add_test(NAME storage_test
  SOURCES storage_test.cpp archive_sessions_test.cpp archive_alignment_test.cpp archive_jobs_test.cpp archive_security_test.cpp scan_codec_test.cpp change_storage_test.cpp covariance_storage_test.cpp
  LIBS vlma_storage vlma_changes vlma_align vlma_io vlma_core SQLite::SQLite3)
