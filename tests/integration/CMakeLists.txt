# End-to-end tests of the real binaries (vlma-server, vlma, vlma-sim) over loopback.
find_package(Python3 REQUIRED COMPONENTS Interpreter)
foreach(scenario archive crash concurrency secure)
  add_test(NAME ServerIntegration.${scenario}
    COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/server_integration.py ${CMAKE_BINARY_DIR}/bin ${scenario})
  set_tests_properties(ServerIntegration.${scenario} PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 1500)
endforeach()
