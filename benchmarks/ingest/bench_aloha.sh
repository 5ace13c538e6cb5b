#!/usr/bin/env bash
# Ingest throughput of `pmp ingest aloha`: writes ALOHA-sized raw-image episodes with h5py
# (tests/ingest/fixtures/make_aloha.py: 3 cameras 480x640, 14 joints), makes the JPEG variant
# from them as ALOHA's recorder does (pmp_aloha_compress_fixture: OpenCV imencode quality 50,
# padded, compress_len), then ingests both with --threads 1 and 2 and reports frames/s (steps)
# from the summary's frames_written and seconds.
#
#   benchmarks/ingest/bench_aloha.sh [PMP_BINARY] [WORK_DIR]
# Environment: EPISODES (4), STEPS (200 per episode), HEIGHT (480), WIDTH (640), THREADS ("1 2"),
# VARIANTS ("raw jpeg"), COMPRESS (the fixture binary; default next to PMP_BINARY's build).
set -euo pipefail
here="$(cd "$(dirname "$0")/../.." && pwd)"
# shellcheck source=common.sh
source "$here/benchmarks/ingest/common.sh"
pmp="${1:-$here/build/tools/pmp}"
work="${2:-$(mktemp -d)}"
episodes="${EPISODES:-4}" steps="${STEPS:-200}" height="${HEIGHT:-480}" width="${WIDTH:-640}"
threads="${THREADS:-1 2}" variants="${VARIANTS:-raw jpeg}"
compress="${COMPRESS:-$(dirname "$pmp")/../tests/ingest/pmp_aloha_compress_fixture}"
raw="$work/aloha_raw_${episodes}x${steps}_${width}x${height}"
jpeg="$work/aloha_jpeg_${episodes}x${steps}_${width}x${height}"
if [[ ! -d "$raw" ]]; then
  echo "writing $episodes episodes x $steps steps (3 cameras ${width}x${height}) to $raw"
  /usr/bin/python3 "$here/tests/ingest/fixtures/make_aloha.py" "$raw" --episodes "$episodes" \
    --steps "$steps" --height "$height" --width "$width"
fi
if [[ " $variants " == *" jpeg "* && ! -d "$jpeg" ]]; then
  echo "compressing to $jpeg"
  "$compress" "$raw" "$jpeg" --quality 50
fi
for v in $variants; do
  in="$raw"
  [[ "$v" == jpeg ]] && in="$jpeg"
  echo "input ($v): $(du -sh "$in" | cut -f1)"
  for t in $threads; do
    ingest_rate "aloha ingest ($v), threads $t" 0 "$work/aloha_ds_${v}_t$t" \
      "$pmp" ingest aloha "$in" "$work/aloha_ds_${v}_t$t" --threads "$t" ${EXTRA:-}
  done
done
