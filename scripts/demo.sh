#!/usr/bin/env bash
# Installs what pmp needs, builds it, and runs pmp's main job on its built-in data.
# Usage: scripts/demo.sh [OUT_DIR]      (the README's main-job command)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
build/tools/pmp --help
build/tools/pmp demo --quick --out "${1:-out/demo}"
