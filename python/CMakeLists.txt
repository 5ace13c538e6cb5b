# The Python package `pmp`: the extension module _pmp (pybind11 bindings of pmp::formats,
# pmp::preprocess and pmp::datasets; no LibTorch) and the pure-Python files around it. The
# build assembles the importable package in <build>/python/pmp/:
#   PYTHONPATH=build/python /usr/bin/python3 -c "import pmp"
# and `cmake --install` puts it in PMP_PYTHON_INSTALL_DIR under the prefix.
set(PMP_PYTHON_BUILD_DIR ${PROJECT_BINARY_DIR}/python CACHE INTERNAL "")

pybind11_add_module(pmp_python_module MODULE
  src/module.cpp src/common.cpp src/types.cpp src/dataset.cpp src/writer.cpp src/preprocess.cpp
  src/loader.cpp)
set_target_properties(pmp_python_module PROPERTIES
  OUTPUT_NAME _pmp
  LIBRARY_OUTPUT_DIRECTORY ${PMP_PYTHON_BUILD_DIR}/pmp)
target_compile_definitions(pmp_python_module PRIVATE PMP_VERSION="${PROJECT_VERSION}")
target_link_libraries(pmp_python_module PRIVATE pmp::formats pmp::preprocess pmp::datasets
                      pmp_warnings)
# Symbols of the static pmp libraries stay inside the module: only PyInit__pmp is exported, so
# nothing clashes with other extensions loaded into the same interpreter.
target_link_options(pmp_python_module PRIVATE -Wl,--exclude-libs,ALL)

# The pure-Python files, copied next to the module (edits are picked up by the next build).
set(PMP_PYTHON_FILES __init__.py __init__.pyi _dataset.py _writer.py _loader.py _policy.py torch.py
                     py.typed)
set(copied)
foreach(f ${PMP_PYTHON_FILES})
  add_custom_command(OUTPUT ${PMP_PYTHON_BUILD_DIR}/pmp/${f}
                     COMMAND ${CMAKE_COMMAND} -E copy_if_different
                             ${CMAKE_CURRENT_SOURCE_DIR}/pmp/${f} ${PMP_PYTHON_BUILD_DIR}/pmp/${f}
                     DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/pmp/${f}
                     COMMENT "python/pmp/${f}")
  list(APPEND copied ${PMP_PYTHON_BUILD_DIR}/pmp/${f})
endforeach()
add_custom_target(pmp_python_files ALL DEPENDS ${copied})
# `ninja pmp_python`: the whole package.
add_custom_target(pmp_python ALL DEPENDS pmp_python_module pmp_python_files)

# Install dir relative to the prefix: Debian's interpreter reads <prefix>/lib/python3.X/
# dist-packages (for /usr/local), others site-packages.
execute_process(
  COMMAND ${Python3_EXECUTABLE} -c
          "import sysconfig as s; p = s.get_path('platlib', 'posix_prefix', vars={'platbase': '@', 'base': '@'})[2:]; print(p.replace('site-packages', 'dist-packages') if 'deb_system' in s.get_scheme_names() else p)"
  OUTPUT_VARIABLE PMP_PYTHON_DEFAULT_INSTALL_DIR OUTPUT_STRIP_TRAILING_WHITESPACE)
set(PMP_PYTHON_INSTALL_DIR ${PMP_PYTHON_DEFAULT_INSTALL_DIR} CACHE STRING
    "Where `cmake --install` puts the pmp Python package, relative to the prefix")
install(TARGETS pmp_python_module LIBRARY DESTINATION ${PMP_PYTHON_INSTALL_DIR}/pmp)
list(TRANSFORM PMP_PYTHON_FILES PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/pmp/ OUTPUT_VARIABLE sources)
install(FILES ${sources} DESTINATION ${PMP_PYTHON_INSTALL_DIR}/pmp)

# pmp.Policy's module: a checkpoint's policy through evaluate::PolicyRunner (LibTorch), apart
# from _pmp so that `import pmp` does not load LibTorch.
if(PMP_WITH_TORCH)
  # common.cpp: the JSON -> Python conversion both modules use.
  pybind11_add_module(pmp_python_policy_module MODULE src/policy.cpp src/common.cpp)
  set_target_properties(pmp_python_policy_module PROPERTIES
    OUTPUT_NAME _pmp_policy
    LIBRARY_OUTPUT_DIRECTORY ${PMP_PYTHON_BUILD_DIR}/pmp)
  target_link_libraries(pmp_python_policy_module PRIVATE pmp::inference pmp::datasets pmp_warnings)
  target_link_options(pmp_python_policy_module PRIVATE -Wl,--exclude-libs,ALL)
  add_dependencies(pmp_python pmp_python_policy_module)
  install(TARGETS pmp_python_policy_module LIBRARY DESTINATION ${PMP_PYTHON_INSTALL_DIR}/pmp)
endif()
