cmake_minimum_required(VERSION 3.22)
project(pmp VERSION 0.1.0 DESCRIPTION "PointMapPolicy toolchain" LANGUAGES C CXX)

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(PmpOptions)       # language level, warnings, sanitizers, ccache, helpers
include(PmpDependencies)  # every find_package the project needs

enable_testing()

# Libraries, in dependency order (each depends only on those above it).
add_subdirectory(formats)
add_subdirectory(ingest)
add_subdirectory(preprocess)
add_subdirectory(datasets)
add_subdirectory(sim)
if(PMP_WITH_TORCH)
  add_subdirectory(train)
  add_subdirectory(evaluate)
endif()
add_subdirectory(benchmarks)  # pmp_bench_lib is used by `pmp bench`
add_subdirectory(tools)

if(PMP_BUILD_TESTS)
  add_subdirectory(tests)
endif()
