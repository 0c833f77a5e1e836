# The web page in a real browser (Debian's chromium + chromium-driver + python3-selenium)
# against the real vlma-server. Debian's python3-selenium lives in the system interpreter,
# so the test runs with /usr/bin/python3 when there is one; it skips (77) without chromium,
# chromedriver or selenium. Screenshots: ${CMAKE_BINARY_DIR}/web-screenshots/.
if(EXISTS /usr/bin/python3)
  set(VLMA_BROWSER_PYTHON /usr/bin/python3)
else()
  find_package(Python3 REQUIRED COMPONENTS Interpreter)
  set(VLMA_BROWSER_PYTHON ${Python3_EXECUTABLE})
endif()
add_test(NAME WebUI.browser
  COMMAND ${VLMA_BROWSER_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/browser_test.py
          ${CMAKE_BINARY_DIR}/bin ${CMAKE_BINARY_DIR}/web-screenshots)
set_tests_properties(WebUI.browser PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 1200)
