#!/usr/bin/env bash
# Ingest throughput of `pmp ingest teleop`: writes a synthetic teleop log with the reference
# recorder (ingest/tools/teleop_recorder_example.py), then ingests it with --threads 1 and 2
# and reports frames/s (control steps written per second; each step holds every camera's
# RGB-D frame) from the summary's frames_written and seconds.
#
#   benchmarks/ingest/bench_teleop.sh [PMP_BINARY] [WORK_DIR]
# Environment: EPISODES (4), SECONDS_PER_EPISODE (10 -> 300 steps at 30 Hz), CAMERAS (3), WIDTH (640),
# HEIGHT (480), THREADS ("1 2"), EXTRA (more ingest flags, e.g. "--rgb-codec zstd").
set -euo pipefail
here="$(cd "$(dirname "$0")/../.." && pwd)"
# shellcheck source=common.sh
source "$here/benchmarks/ingest/common.sh"
pmp="${1:-$here/build/tools/pmp}"
work="${2:-$(mktemp -d)}"
episodes="${EPISODES:-4}" seconds="${SECONDS_PER_EPISODE:-10}" cameras="${CAMERAS:-3}"
width="${WIDTH:-640}" height="${HEIGHT:-480}" threads="${THREADS:-1 2}"
logs="$work/teleop_logs"
if [[ ! -d "$logs" ]]; then
  echo "writing $episodes episodes x ${seconds}s, $cameras cameras ${width}x${height} RGB-D PNG to $logs"
  /usr/bin/python3 "$here/ingest/tools/teleop_recorder_example.py" "$logs" --episodes "$episodes" \
    --seconds "$seconds" --cameras "$cameras" --width "$width" --height "$height" --fps 30
fi
for t in $threads; do
  ingest_rate "teleop ingest, threads $t (steps)" "$cameras" "$work/teleop_ds_t$t" \
    "$pmp" ingest teleop "$logs" "$work/teleop_ds_t$t" --rate 30 --threads "$t" ${EXTRA:-}
done
