# The Python package's pytest suites, one ctest test per file (python_<name> for
# test_<name>.py). They import the package from <build>/python and run the pmp CLI
# ($PMP_BINARY) for the cross-checks with C++.
file(GLOB PMP_PYTHON_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.py)
foreach(file ${PMP_PYTHON_TESTS})
  get_filename_component(stem ${file} NAME_WE)
  string(REGEX REPLACE "^test_" "" name ${stem})
  add_test(NAME python_${name}
           COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${file}
           WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  set_tests_properties(python_${name} PROPERTIES
    ENVIRONMENT "PYTHONPATH=${PMP_PYTHON_BUILD_DIR};PMP_BINARY=$<TARGET_FILE:pmp>;PYTHONDONTWRITEBYTECODE=1"
    TIMEOUT 300)
endforeach()
