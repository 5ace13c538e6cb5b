# `cmake --install` output used by another CMake project (find_package(pmp COMPONENTS ...)).
add_test(NAME install_external_project
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/install_test.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(install_external_project PROPERTIES TIMEOUT 600)
