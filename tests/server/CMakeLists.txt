find_package(ZLIB REQUIRED)
vlma_add_test(NAME transport_test
  SOURCES
    http_body_test.cpp
    hardening_test.cpp
    metrics_test.cpp
    rest_gateway_test.cpp
    transport_test.cpp
    web_assets_test.cpp
  LIBS vlma_transport PkgConfig::CPPHTTPLIB ZLIB::ZLIB)
target_compile_definitions(transport_test PRIVATE VLMA_WEB_DIR="${PROJECT_SOURCE_DIR}/web")
vlma_add_test(NAME service_test
  SOURCES service_test.cpp service_bad_inputs_test.cpp jobs_test.cpp tar_test.cpp disk_full_test.cpp
  LIBS vlma_service vlma_sim vlma_transport vlma_align vlma_io vlma_core PkgConfig::CPPHTTPLIB)
vlma_add_test(NAME map_tiles_test
  SOURCES map_tiles_test.cpp
  LIBS vlma_service vlma_storage vlma_align vlma_io vlma_core)
vlma_add_test(NAME access_test
  SOURCES access_test.cpp
  LIBS vlma_service vlma_sim vlma_transport vlma_align vlma_io vlma_core PkgConfig::CPPHTTPLIB)
# The bad-input table: every row of docs/bad_inputs.md is one test (the test reads it).
vlma_add_test(NAME bad_input_test
  SOURCES bad_input_test.cpp
  LIBS vlma_service vlma_client_util vlma_sim vlma_transport vlma_io vlma_core PkgConfig::CPPHTTPLIB)
target_compile_definitions(bad_input_test PRIVATE VLMA_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
vlma_add_test(NAME changes_api_test
  SOURCES changes_api_test.cpp
  LIBS vlma_service vlma_sim vlma_transport vlma_align vlma_io vlma_core PkgConfig::CPPHTTPLIB)
# The alignment uncertainty through the API, REST and CLI, over an archive written by the
# storage fixtures (no alignment runs). Links SQLite for the fixtures' raw access.
find_package(SQLite3 REQUIRED)
vlma_add_test(NAME uncertainty_api_test
  SOURCES uncertainty_api_test.cpp
  LIBS vlma_service vlma_storage vlma_transport vlma_align vlma_io vlma_core PkgConfig::CPPHTTPLIB SQLite::SQLite3)
target_include_directories(uncertainty_api_test PRIVATE ${PROJECT_SOURCE_DIR}/tests/storage)
add_dependencies(uncertainty_api_test vlma)
