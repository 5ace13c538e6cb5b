cmake_minimum_required(VERSION 3.22)
project(pmp VERSION 0.1.0 DESCRIPTION "PointMapPolicy toolchain" LANGUAGES C CXX)

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
include(PmpOptions)       # language level, warnings, sanitizers, ccache, helpers
include(PmpDependencies)  # every find_package the project needs

enable_testing()

# Libraries, in dependency order (each depends only on those above it).
add_subdirectory(core)     # status, errors, randomness, geometry, files, text (no pmp deps)
add_subdirectory(plot)     # charts and picture grids
add_subdirectory(formats)
add_subdirectory(ingest)
add_subdirectory(preprocess)
add_subdirectory(datasets)
add_subdirectory(sim)
if(PMP_WITH_TORCH)
  add_subdirectory(train)
endif()
add_subdirectory(evaluate)  # without LibTorch: scoring and reports only
add_subdirectory(benchmarks)  # pmp_bench_lib is used by `pmp bench`
add_subdirectory(tools)

if(PMP_BUILD_TESTS)
  add_subdirectory(tests)
endif()

# `cmake --build build --target format` rewrites sources with clang-format; `format-check` fails
# on any difference.
find_program(PMP_CLANG_FORMAT clang-format)
if(PMP_CLANG_FORMAT)
  file(GLOB_RECURSE PMP_ALL_SOURCES CONFIGURE_DEPENDS
       ${PROJECT_SOURCE_DIR}/core/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/formats/*.[ch]pp ${PROJECT_SOURCE_DIR}/ingest/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/plot/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/preprocess/*.[ch]pp ${PROJECT_SOURCE_DIR}/sim/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/datasets/*.[ch]pp ${PROJECT_SOURCE_DIR}/evaluate/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/train/*.[ch]pp ${PROJECT_SOURCE_DIR}/tools/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/tests/*.[ch]pp ${PROJECT_SOURCE_DIR}/benchmarks/*.[ch]pp)
  add_custom_target(format COMMAND ${PMP_CLANG_FORMAT} -i ${PMP_ALL_SOURCES})
  add_custom_target(format-check COMMAND ${PMP_CLANG_FORMAT} --dry-run --Werror ${PMP_ALL_SOURCES})
endif()
