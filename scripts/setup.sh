#!/usr/bin/env bash
# Installs every Debian package pmp needs and builds it. Idempotent: safe to re-run.
# Usage: scripts/setup.sh [--no-build] [build-dir]
set -euo pipefail
cd "$(dirname "$0")/.."

PACKAGES=(
  build-essential cmake ninja-build ccache pkg-config git
  clang libclang-rt-14-dev clang-format
  libtorch-dev libopenblas0-openmp libopenblas-dev
  libopencv-dev libpcl-dev libeigen3-dev libsuitesparse-dev libassimp-dev libmujoco-dev
  libhdf5-dev zlib1g-dev libzstd-dev liblz4-dev
  nlohmann-json3-dev libcli11-dev libspdlog-dev libfmt-dev libyaml-cpp-dev libgloo-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  python3 python3-numpy python3-h5py python3-torch
  pybind11-dev python3-dev python3-pytest
  libcpp-httplib-dev libjs-three chromium fonts-liberation libsqlite3-dev
)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${#missing[@]} packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
# LibTorch links whatever libblas.so.3 the alternatives system points at; pick OpenBLAS (OpenMP).
if command -v update-alternatives >/dev/null; then
  for alt in libblas.so.3-x86_64-linux-gnu liblapack.so.3-x86_64-linux-gnu; do
    cand=$(update-alternatives --list "$alt" 2>/dev/null | grep openblas-openmp | head -n1 || true)
    [ -n "$cand" ] && update-alternatives --set "$alt" "$cand" >/dev/null 2>&1 || true
  done
fi

# The tests' independent ROS 2 bag writers (tests/fixtures/node: @mcap/core,
# @foxglove/rosmsg2-serialization), pinned by package-lock.json. Installed here, never at test
# time; without Node the rosbag2 tests fail and say so.
# @mcap/core needs Node >= 20 (nodesource's nodejs package; Debian 12's nodejs is 18).
if command -v npm >/dev/null; then
  npm ci --prefix tests/fixtures/node --no-audit --no-fund --loglevel=error ||
    echo "setup: npm ci in tests/fixtures/node failed: the rosbag2 ingest tests will fail" >&2
else
  echo "setup: npm not found: the rosbag2 ingest tests need Node.js >= 20 with npm" >&2
fi

[ "${1:-}" = "--no-build" ] && exit 0
BUILD_DIR=${1:-build}
cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo
cmake --build "$BUILD_DIR" -j"$(nproc)"
