# Every third-party dependency, found once here. All are Debian 12 packages installed by
# scripts/setup.sh.
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(zstd REQUIRED)
pkg_check_modules(LZ4 REQUIRED IMPORTED_TARGET liblz4)
find_package(ZLIB REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs calib3d videoio)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(CHOLMOD REQUIRED)   # cmake/FindCHOLMOD.cmake (SuiteSparse ships no CMake config)
find_package(assimp REQUIRED)
find_package(mujoco REQUIRED)
# PCL's config is noisy and slow; only the components pmp uses.
find_package(PCL 1.12 REQUIRED COMPONENTS common kdtree search filters)
find_package(yaml-cpp REQUIRED)  # trainer configuration files (train/), rosbag2 metadata and maps
find_package(SQLite3 REQUIRED)   # rosbag2's SQLite storage (ingest/)
if(PMP_WITH_TORCH)
  find_package(Torch REQUIRED)
endif()
if(PMP_BUILD_TESTS)
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()
if(PMP_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
endif()

# The Python package (python/): ON by default when pybind11, Python 3 (interpreter and
# development files) and NumPy are found. Off under the sanitizers and fuzzing: an
# ASan-instrumented extension cannot load into the uninstrumented interpreter.
# The interpreter is Debian's /usr/bin/python3 unless Python3_EXECUTABLE says otherwise: the
# python3 first on PATH may be another installation without NumPy or the Debian packages.
set(PMP_PYTHON_DEFAULT OFF)
if(NOT PMP_SANITIZE AND NOT PMP_FUZZ)
  if(NOT Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
    set(Python3_EXECUTABLE /usr/bin/python3 CACHE FILEPATH "Python interpreter of the pmp package")
  endif()
  find_package(Python3 COMPONENTS Interpreter Development.Module QUIET)
  if(Python3_FOUND)
    find_package(pybind11 CONFIG QUIET)  # after Python3: pybind11 then uses its targets
    execute_process(COMMAND ${Python3_EXECUTABLE} -c "import numpy"
                    RESULT_VARIABLE PMP_PYTHON_NUMPY_MISSING OUTPUT_QUIET ERROR_QUIET)
    if(pybind11_FOUND AND NOT PMP_PYTHON_NUMPY_MISSING)
      set(PMP_PYTHON_DEFAULT ON)
    endif()
  endif()
endif()
option(PMP_PYTHON "Build the Python package (import pmp; needs pybind11, Python 3, NumPy)"
       ${PMP_PYTHON_DEFAULT})
if(PMP_PYTHON AND (PMP_SANITIZE OR PMP_FUZZ))
  message(STATUS "PMP_PYTHON is off under PMP_SANITIZE/PMP_FUZZ (an instrumented extension "
                 "cannot load into python3)")
  set(PMP_PYTHON OFF)
elseif(PMP_PYTHON AND NOT PMP_PYTHON_DEFAULT)
  message(FATAL_ERROR "PMP_PYTHON=ON needs pybind11 (pybind11-dev), Python 3 development files "
                      "(python3-dev) and NumPy (python3-numpy) for ${Python3_EXECUTABLE}")
endif()

# `pmp view`: the HTTP server (cpp-httplib, Debian's shared build; its Cflags carry the
# feature defines the library was built with, which the header must see too) and three.js,
# whose files are embedded into the binary (view/CMakeLists.txt).
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
set(PMP_THREE_JS_DIR /usr/share/javascript/three CACHE PATH "three.js (Debian libjs-three)")
foreach(f build/three.min.js examples/js/controls/OrbitControls.js)
  if(NOT EXISTS ${PMP_THREE_JS_DIR}/${f})
    message(FATAL_ERROR "pmp view needs ${PMP_THREE_JS_DIR}/${f} (Debian package libjs-three)")
  endif()
endforeach()
