#!/usr/bin/env bash
# Builds pmp's libraries and the CLI with unity builds off (every source compiled alone), so
# that two sources relying on each other's includes or sharing a file-local name are caught.
# The normal build compiles sources in unity batches, which hides both.
# Usage: scripts/check-nonunity.sh [--torch] [JOBS]
#   --torch  also the LibTorch parts (train/, pmp::inference; much longer)
set -euo pipefail
cd "$(dirname "$0")/.."
torch=OFF
if [ "${1:-}" = "--torch" ]; then torch=ON; shift; fi
jobs=${1:-$(nproc)}
cmake -S . -B build-nonunity -G Ninja -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG=-g0 \
  -DPMP_UNITY_BUILD=OFF -DPMP_WITH_TORCH=$torch -DPMP_BUILD_TESTS=OFF -DPMP_BUILD_BENCHMARKS=OFF \
  > /dev/null
start=$(date +%s)
cmake --build build-nonunity -j"$jobs"
echo "non-unity build passed in $(( $(date +%s) - start )) s (LibTorch parts: $torch)"
