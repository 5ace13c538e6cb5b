# Build options shared by every target. All options are prefixed PMP_.
option(PMP_WITH_TORCH "Build the LibTorch parts (train/, evaluate/)" ON)
option(PMP_BUILD_TESTS "Build the GoogleTest suite" ON)
option(PMP_BUILD_BENCHMARKS "Build the benchmarks" ON)
option(PMP_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(PMP_FUZZ "Build libFuzzer targets (needs clang)" OFF)
option(PMP_WERROR "Treat warnings as errors" OFF)
# PMP_PYTHON (the `import pmp` package, python/) is declared in PmpDependencies.cmake: its
# default depends on whether pybind11 and a Python interpreter with NumPy are found.
# Unity builds (batches of 8 sources) halve a clean build; scripts/check-nonunity.sh builds
# with them off, so that a file-local name two sources of a batch share cannot hide.
option(PMP_UNITY_BUILD "Compile pmp's libraries and the CLI in unity batches" ON)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()
# Debug information of optimised builds: "lines" (-g1: file:line in backtraces, perf and
# sanitizer reports, about 15 % less compile time and objects a third the size) or "full" (-g,
# for stepping through optimised code in a debugger).
set(PMP_DEBUG_INFO lines CACHE STRING "RelWithDebInfo debug information: lines or full")
set_property(CACHE PMP_DEBUG_INFO PROPERTY STRINGS lines full)
if(PMP_DEBUG_INFO STREQUAL "lines")
  add_compile_options($<$<CONFIG:RelWithDebInfo>:-g1>)  # after the build type's -g, so it wins
elseif(NOT PMP_DEBUG_INFO STREQUAL "full")
  message(FATAL_ERROR "PMP_DEBUG_INFO must be lines or full, not '${PMP_DEBUG_INFO}'")
endif()

find_program(PMP_CCACHE ccache)
if(PMP_CCACHE)
  set(CMAKE_C_COMPILER_LAUNCHER ${PMP_CCACHE})
  set(CMAKE_CXX_COMPILER_LAUNCHER ${PMP_CCACHE})
endif()

# Warnings for pmp's own targets (not for third-party headers, which are SYSTEM includes).
add_library(pmp_warnings INTERFACE)
target_compile_options(pmp_warnings INTERFACE -Wall -Wextra -Wpedantic -Wno-missing-field-initializers)
if(PMP_WERROR)
  target_compile_options(pmp_warnings INTERFACE -Werror)
endif()

if(PMP_FUZZ)  # instrument everything for coverage; the fuzz binary adds the libFuzzer driver
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()
if(PMP_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

# pmp_add_library(<name> SOURCES ... PUBLIC_DEPS ... PRIVATE_DEPS ...)
# Creates pmp_<name> with alias pmp::<name>, public headers under the folder's include/
# (<name> is the folder's name, or one of the libraries a folder holds, as evaluate/ does).
# Every library is installed and exported (cmake/pmpConfig.cmake.in).
function(pmp_add_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;PUBLIC_DEPS;PRIVATE_DEPS" ${ARGN})
  set(target pmp_${name})
  add_library(${target} STATIC ${ARG_SOURCES})
  # Compiled in batches of 8 sources (a unity build): the headers every file of a library
  # shares (JSON, HDF5, OpenCV, LibTorch) are parsed and instantiated once per batch. File-local
  # names must therefore be unique within a library.
  set_target_properties(${target} PROPERTIES UNITY_BUILD ${PMP_UNITY_BUILD} UNITY_BUILD_BATCH_SIZE 8)
  add_library(pmp::${name} ALIAS ${target})
  set_target_properties(${target} PROPERTIES EXPORT_NAME ${name})
  target_include_directories(${target} PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                                              $<INSTALL_INTERFACE:include>)
  target_link_libraries(${target} PUBLIC ${ARG_PUBLIC_DEPS}
                        PRIVATE ${ARG_PRIVATE_DEPS} $<BUILD_INTERFACE:pmp_warnings>)
endfunction()
