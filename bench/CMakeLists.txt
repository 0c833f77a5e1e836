# Benchmarks. PCL appears only here, as the side-by-side baseline; its include paths,
# definitions and link flags stay local to the bench target.
# PCL's 2d/features components probe VTK optionally; the bench needs no visualisation, and
# Debian's VTK config drags in MPI targets. Skip it (directory scope: bench/ only).
set(CMAKE_DISABLE_FIND_PACKAGE_VTK TRUE)
find_package(PCL 1.13 QUIET REQUIRED COMPONENTS common registration kdtree search)

add_executable(registration_bench registration_bench.cpp)
target_include_directories(registration_bench SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(registration_bench PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(registration_bench PRIVATE vlma_align vlma_io vlma_core ${PCL_LIBRARIES})
# GCC 12 reports a false -Warray-bounds inside PCL's inlined SVD estimator (a 4-wide load of
# an Eigen::Vector3f); it comes from PCL's headers, not ours, and only after inlining, which
# the SYSTEM include does not silence.
target_compile_options(registration_bench PRIVATE -Wno-array-bounds)

# Cuts a registration pair (two 2R+1-scan aggregates around truly matching times, plus the
# ground-truth transform) from two simulated sessions, for registration_bench --source/--target
# (used by bench/paper_tables.sh). No PCL.
add_executable(dump_aggregate dump_aggregate.cpp)
target_link_libraries(dump_aggregate PRIVATE vlma_align vlma_io vlma_core)

# Scores `vlma changes` outputs against the simulator's truth (bench/change_bench.sh).
find_package(jsoncpp CONFIG REQUIRED)
add_executable(change_score change_score.cpp)
target_include_directories(change_score PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(change_score PRIVATE vlma_io vlma_core JsonCpp::JsonCpp)
