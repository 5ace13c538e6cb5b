# GoogleTest suite, mirroring the source folders. pmp_add_test(<name> <sources...> LIBS ...)
function(pmp_add_test name)
  cmake_parse_arguments(ARG "" "" "LIBS" ${ARGN})
  add_executable(${name} ${ARG_UNPARSED_ARGUMENTS} ${PROJECT_SOURCE_DIR}/tests/test_main.cpp)
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gmock pmp_warnings)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
  gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60
                       PROPERTIES ENVIRONMENT "PMP_BINARY=$<TARGET_FILE:pmp>")
endfunction()

add_subdirectory(formats)
add_subdirectory(preprocess)
add_subdirectory(tools)
add_subdirectory(fuzz)
