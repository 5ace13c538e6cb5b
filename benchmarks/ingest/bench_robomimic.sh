#!/usr/bin/env bash
# Ingest throughput of `pmp ingest robomimic`: writes a robomimic/RoboCasa-sized file with h5py
# (tests/ingest/fixtures/make_robomimic.py: 2 cameras, 128x128 RGB gzip-compressed as robomimic
# ships them, plus z-buffer depth), then ingests it with --threads 1 and 2 and reports frames/s
# (steps) from the summary's frames_written and seconds.
#
#   benchmarks/ingest/bench_robomimic.sh [PMP_BINARY] [WORK_DIR]
# Environment: DEMOS (20), STEPS (150 per demo), SIZE (128), DEPTH (zbuffer; meters or none),
# THREADS ("1 2"), EXTRA (more ingest flags, e.g. "--flip yes").
set -euo pipefail
here="$(cd "$(dirname "$0")/../.." && pwd)"
# shellcheck source=common.sh
source "$here/benchmarks/ingest/common.sh"
pmp="${1:-$here/build/tools/pmp}"
work="${2:-$(mktemp -d)}"
demos="${DEMOS:-20}" steps="${STEPS:-150}" size="${SIZE:-128}" depth="${DEPTH:-zbuffer}"
threads="${THREADS:-1 2}"
file="$work/robomimic_${demos}x${steps}_${size}_${depth}.hdf5"
if [[ ! -f "$file" ]]; then
  echo "writing $demos demos x $steps steps (2 cameras ${size}x${size} RGB gzip + $depth depth) to $file"
  /usr/bin/python3 "$here/tests/ingest/fixtures/make_robomimic.py" "$file" --demos "$demos" \
    --steps "$steps" --height "$size" --width "$size" --depth "$depth" --gzip
fi
echo "input: $(du -sh "$file" | cut -f1)"
for t in $threads; do
  ingest_rate "robomimic ingest, threads $t" 0 "$work/robomimic_ds_t$t" \
    "$pmp" ingest robomimic "$file" "$work/robomimic_ds_t$t" --threads "$t" ${EXTRA:-}
done
