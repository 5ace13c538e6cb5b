#!/usr/bin/env bash
# Installs what pmp needs, builds it, and runs the whole test suite twice: the normal build
# and an AddressSanitizer/UndefinedBehaviorSanitizer build (without the LibTorch parts).
# Usage: scripts/test.sh            (the README's test command; CI runs exactly this)
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=$(nproc)

scripts/setup.sh --no-build

echo "== build (RelWithDebInfo) =="
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo
cmake --build build -j"$JOBS"
echo "== format-check (clang-format; 'cmake --build build --target format' fixes) =="
cmake --build build --target format-check
echo "== tests =="
ctest --test-dir build --output-on-failure -j"$JOBS" --timeout 600

echo "== build (address + undefined sanitizers) =="
# Line tables only (-g1): sanitizer reports still name file and line, and the build is faster.
cmake -S . -B build-asan -G Ninja -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG=-g1 \
  -DCMAKE_C_FLAGS_DEBUG=-g1 -DPMP_SANITIZE=ON -DPMP_WITH_TORCH=OFF -DPMP_BUILD_BENCHMARKS=OFF
cmake --build build-asan -j"$JOBS"
echo "== tests under sanitizers =="
ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
  ctest --test-dir build-asan --output-on-failure -j"$JOBS" --timeout 900
echo "== all tests passed =="
