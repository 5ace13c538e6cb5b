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
add_subdirectory(view)      # `pmp view`: the browser viewer's server and page
add_subdirectory(benchmarks)  # pmp_bench_lib is used by `pmp bench`
add_subdirectory(tools)
if(PMP_PYTHON)
  add_subdirectory(python)  # `import pmp`: bindings of formats, preprocess and datasets
endif()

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
       ${PROJECT_SOURCE_DIR}/view/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/train/*.[ch]pp ${PROJECT_SOURCE_DIR}/tools/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/tests/*.[ch]pp ${PROJECT_SOURCE_DIR}/benchmarks/*.[ch]pp
       ${PROJECT_SOURCE_DIR}/python/*.[ch]pp)
  add_custom_target(format COMMAND ${PMP_CLANG_FORMAT} -i ${PMP_ALL_SOURCES})
  add_custom_target(format-check COMMAND ${PMP_CLANG_FORMAT} --dry-run --Werror ${PMP_ALL_SOURCES})
endif()

# Install: the libraries a robot or another tool links without LibTorch or MuJoCo, their
# headers and a CMake package, so that another project can
#   find_package(pmp REQUIRED COMPONENTS serve formats datasets)
#   target_link_libraries(app PRIVATE pmp::serve pmp::datasets)
# (tests/install builds such a project against `cmake --install` output).
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
# pmp_plot is there because formats links it (privately: `pmp render` draws through it).
set(PMP_INSTALLED_LIBRARIES pmp_core pmp_plot pmp_formats pmp_serve pmp_preprocess pmp_datasets)
install(TARGETS ${PMP_INSTALLED_LIBRARIES} EXPORT pmpTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY core/include/ formats/include/ preprocess/include/ datasets/include/
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES evaluate/include/pmp/evaluate/observation.hpp
              evaluate/include/pmp/evaluate/serve_protocol.hpp
              evaluate/include/pmp/evaluate/client.hpp evaluate/include/pmp/evaluate/server.hpp
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/pmp/evaluate)
set(PMP_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/pmp)
install(EXPORT pmpTargets NAMESPACE pmp:: DESTINATION ${PMP_CMAKE_DIR})
configure_package_config_file(cmake/pmpConfig.cmake.in ${PROJECT_BINARY_DIR}/pmpConfig.cmake
                              INSTALL_DESTINATION ${PMP_CMAKE_DIR})
write_basic_package_version_file(${PROJECT_BINARY_DIR}/pmpConfigVersion.cmake
                                 VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
install(FILES ${PROJECT_BINARY_DIR}/pmpConfig.cmake ${PROJECT_BINARY_DIR}/pmpConfigVersion.cmake
              cmake/FindCHOLMOD.cmake
        DESTINATION ${PMP_CMAKE_DIR})
