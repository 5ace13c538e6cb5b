#!/bin/bash
# Installs the built pmp into a scratch prefix, builds tests/install/external against it with
# find_package(pmp COMPONENTS serve formats datasets), runs it and checks what it prints.
# Usage: install_test.sh BUILD_DIR SOURCE_DIR
set -euo pipefail
build=$1
src=$2
scratch=$(mktemp -d /tmp/pmp_install_test.XXXXXX)
trap 'rm -rf "$scratch"' EXIT
cmake --install "$build" --prefix "$scratch/prefix" > "$scratch/install.log"
test -f "$scratch/prefix/lib/cmake/pmp/pmpConfig.cmake" || { echo "no pmpConfig.cmake installed"; exit 1; }
test -f "$scratch/prefix/include/pmp/evaluate/client.hpp" || { echo "no serve headers installed"; exit 1; }
# The robot-side headers must not pull in LibTorch or MuJoCo.
if grep -rlE "torch/|mujoco" "$scratch/prefix/include" > "$scratch/leaks"; then
  echo "installed headers include LibTorch or MuJoCo:"; cat "$scratch/leaks"; exit 1
fi
# The Python package, where the build has one (PMP_PYTHON): it imports from the prefix alone.
if compgen -G "$build/python/pmp/_pmp*.so" > /dev/null; then
  module=$(find "$scratch/prefix" -name "_pmp*.so" | head -n1)
  [ -n "$module" ] || { echo "the Python module _pmp was not installed"; exit 1; }
  site=$(dirname "$(dirname "$module")")
  python=$(sed -n 's/^Python3_EXECUTABLE:FILEPATH=//p' "$build/CMakeCache.txt")
  (cd "$scratch" && PYTHONPATH="$site" "${python:-/usr/bin/python3}" -c \
    "import pmp, sys; sys.exit(0 if pmp.__file__.startswith('$site') else 1)") ||
    { echo "the installed Python package does not import from $site"; exit 1; }
fi
launcher=()
command -v ccache > /dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
cmake -S "$src/tests/install/external" -B "$scratch/build" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_PREFIX_PATH="$scratch/prefix" "${launcher[@]}" > "$scratch/configure.log" 2>&1 ||
  { cat "$scratch/configure.log"; exit 1; }
cmake --build "$scratch/build" > "$scratch/build.log" 2>&1 || { cat "$scratch/build.log"; exit 1; }
out=$("$scratch/build/consumer" "$scratch/dataset")
echo "$out"
[ "$out" = "ok 2 valid uint8 [4,4,3]" ] || { echo "unexpected output: $out"; exit 1; }
echo "install test passed"
