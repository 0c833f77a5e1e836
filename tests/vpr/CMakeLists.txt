vlma_add_test(NAME vpr_test
  SOURCES
    features_test.cpp
    vocabulary_test.cpp
    image_database_test.cpp
    verify_test.cpp
    real_data_test.cpp
  LIBS vlma_align vlma_io vlma_core)
