# GoogleTest suite, mirroring the source folders.
#   pmp_add_test(<name> <sources...> LIBS ... [OWN_PCH] [COST seconds])
# COST: the tests' expected seconds. ctest starts the costliest first (a clean checkout has no
# timing history), so minute-long end-to-end tests overlap the short ones instead of running
# alone at the end.
# Test sources share one precompiled header (GoogleTest, gmock, nlohmann/json: ~6 s of parsing
# per file, more under ASan) and one compiled main(). Tests that precompile their own header
# (LibTorch ones) pass OWN_PCH.
add_library(pmp_test_main OBJECT test_main.cpp)
target_link_libraries(pmp_test_main PRIVATE GTest::gtest GTest::gmock nlohmann_json::nlohmann_json
                      pmp_warnings)
# The header is shared with executables, which compile with -fPIE: build it the same way.
set_target_properties(pmp_test_main PROPERTIES POSITION_INDEPENDENT_CODE OFF)
target_compile_options(pmp_test_main PRIVATE -fPIE)
target_precompile_headers(pmp_test_main PRIVATE <gtest/gtest.h> <gmock/gmock.h>
                          <nlohmann/json.hpp> <filesystem> <map> <string> <vector>)

function(pmp_add_test name)
  cmake_parse_arguments(ARG "OWN_PCH" "COST" "LIBS" ${ARGN})
  if(NOT ARG_COST)
    set(ARG_COST 0)
  endif()
  add_executable(${name} ${ARG_UNPARSED_ARGUMENTS} $<TARGET_OBJECTS:pmp_test_main>)
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gmock
                        nlohmann_json::nlohmann_json pmp_warnings)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
  if(NOT ARG_OWN_PCH)
    target_precompile_headers(${name} REUSE_FROM pmp_test_main)
  endif()
  gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60
                       PROPERTIES ENVIRONMENT "PMP_BINARY=$<TARGET_FILE:pmp>" COST ${ARG_COST})
endfunction()

add_subdirectory(core)
add_subdirectory(plot)
add_subdirectory(formats)
add_subdirectory(preprocess)
add_subdirectory(datasets)
add_subdirectory(ingest)
add_subdirectory(sim)
add_subdirectory(tools)
add_subdirectory(fuzz)
if(PMP_WITH_TORCH)
  add_subdirectory(train)
endif()
add_subdirectory(evaluate)  # its LibTorch tests are guarded inside
add_subdirectory(view)
if(PMP_PYTHON)
  add_subdirectory(python)  # pytest suites of the Python package
endif()
if(NOT PMP_SANITIZE AND NOT PMP_FUZZ)  # an external project against the installed tree
  add_subdirectory(install)
endif()
