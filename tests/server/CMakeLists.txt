vlma_add_test(NAME transport_test
  SOURCES
    hardening_test.cpp
    metrics_test.cpp
    rest_gateway_test.cpp
    transport_test.cpp
  LIBS vlma_transport PkgConfig::CPPHTTPLIB)
vlma_add_test(NAME service_test
  SOURCES service_test.cpp
  LIBS vlma_service vlma_sim vlma_transport vlma_align vlma_io vlma_core PkgConfig::CPPHTTPLIB)
vlma_add_test(NAME access_test
  SOURCES access_test.cpp
  LIBS vlma_service vlma_sim vlma_transport vlma_align vlma_io vlma_core PkgConfig::CPPHTTPLIB)
