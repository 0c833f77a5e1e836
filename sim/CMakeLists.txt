find_package(OpenMP REQUIRED)
add_library(vlma_sim raycast.cpp texture.cpp scene.cpp motion.cpp sensors.cpp simulator.cpp)
target_include_directories(vlma_sim PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(vlma_sim PUBLIC vlma_io vlma_core PRIVATE OpenMP::OpenMP_CXX)
# The renderer's hot loops: allow the compiler to vectorise floating point freely is NOT
# enabled (determinism across builds matters more than the last 10 %).
add_executable(vlma-sim main.cpp)
find_package(CLI11 CONFIG REQUIRED)
target_link_libraries(vlma-sim PRIVATE vlma_sim CLI11::CLI11)
