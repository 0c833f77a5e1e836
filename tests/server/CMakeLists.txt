vlma_add_test(NAME transport_test
  SOURCES
    metrics_test.cpp
    rest_gateway_test.cpp
    transport_test.cpp
  LIBS vlma_transport PkgConfig::CPPHTTPLIB)
