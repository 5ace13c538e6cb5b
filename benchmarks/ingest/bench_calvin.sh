#!/usr/bin/env bash
# Ingest throughput of `pmp ingest calvin`: writes a CALVIN-sized split with NumPy
# (tests/ingest/fixtures/make_calvin.py: 200x200 static and 84x84 wrist RGB-D frames, one
# np.savez_compressed .npz per frame, as CALVIN ships them), then ingests it with --threads 1
# and 2 and reports frames/s from the summary's frames_written and seconds.
#
#   benchmarks/ingest/bench_calvin.sh [PMP_BINARY] [WORK_DIR]
# Environment: EPISODES (20), FRAMES (100 per episode -> 2000 frames), MODE (deflated; stored or
# mixed), THREADS ("1 2"), EXTRA (more ingest flags, e.g. "--annotated-only").
set -euo pipefail
here="$(cd "$(dirname "$0")/../.." && pwd)"
# shellcheck source=common.sh
source "$here/benchmarks/ingest/common.sh"
pmp="${1:-$here/build/tools/pmp}"
work="${2:-$(mktemp -d)}"
episodes="${EPISODES:-20}" frames="${FRAMES:-100}" mode="${MODE:-deflated}" threads="${THREADS:-1 2}"
split="$work/calvin_${mode}_${episodes}x${frames}"
if [[ ! -d "$split" ]]; then
  echo "writing $episodes episodes x $frames frames ($mode npz, 200x200 + 84x84 RGB-D) to $split"
  /usr/bin/python3 "$here/tests/ingest/fixtures/make_calvin.py" "$split" --episodes "$episodes" \
    --frames "$frames" --static 200x200 --gripper 84x84 --start-id 0 --gap 0 --mode "$mode"
fi
echo "input: $(du -sh "$split" | cut -f1) in $(ls "$split" | grep -c '^episode_') frame files"
for t in $threads; do
  ingest_rate "calvin ingest, threads $t" 0 "$work/calvin_ds_t$t" \
    "$pmp" ingest calvin "$split" "$work/calvin_ds_t$t" --threads "$t" ${EXTRA:-}
done
