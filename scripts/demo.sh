#!/usr/bin/env bash
# Installs what pmp needs, builds it, and runs pmp's main job on its built-in data.
# Usage: scripts/demo.sh [--quick] [OUT_DIR]      (the README's main-job command)
#   default: `pmp demo`, all seven tasks (about 11 minutes on 2 cores; budget 20)
#   --quick: `pmp demo --quick`, two tasks, the CI smoke test (under a minute; budget 3)
set -euo pipefail
cd "$(dirname "$0")/.."
QUICK=()
if [ "${1:-}" = "--quick" ]; then
  QUICK=(--quick)
  shift
fi
scripts/setup.sh
build/tools/pmp --help
build/tools/pmp demo "${QUICK[@]}" --out "${1:-out/demo}"
