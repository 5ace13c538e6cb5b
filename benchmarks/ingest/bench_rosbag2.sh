#!/usr/bin/env bash
# `pmp ingest rosbag2` throughput against the raw read rate of the same MCAP file, measured in
# the same run: writes an MCAP bag with the tests' independent writer
# (tests/fixtures/node/write_mcap.js: @mcap/core, zstd chunks) holding one RGB-D camera
# (rgb8 + 16UC1 depth, WIDTHxHEIGHT at 30 fps) and leader/follower joint states at 100 Hz, then
#   1. raw read: `pmp ingest rosbag2 BAG --list --json` scans every record, decompresses and
#      CRC-checks every chunk and decodes the first message per topic: frames/s = colour
#      messages / scan seconds, and MB/s of the file;
#   2. ingest: `pmp ingest rosbag2 BAG OUT --map ...` with --threads 1 (one bag is one episode),
#      for each codec in CODECS: frames/s from the summary (steps written per second; a step
#      holds the camera's RGB-D frame).
#
#   benchmarks/ingest/bench_rosbag2.sh [PMP_BINARY] [WORK_DIR]
# Environment: SECONDS_PER_BAG (10 -> 300 frames), WIDTH (640), HEIGHT (480),
# CODECS ("lz4 png"), COMPRESSION (zstd | lz4 | none).
set -euo pipefail
here="$(cd "$(dirname "$0")/../.." && pwd)"
# shellcheck source=common.sh
source "$here/benchmarks/ingest/common.sh"
pmp="${1:-$here/build/tools/pmp}"
work="${2:-$(mktemp -d)}"
mkdir -p "$work"
seconds="${SECONDS_PER_BAG:-10}" width="${WIDTH:-640}" height="${HEIGHT:-480}"
codecs="${CODECS:-lz4 png}" compression="${COMPRESSION:-zstd}"
[[ "$compression" == none ]] && compression=""
bag="$work/bench_${width}x${height}_${seconds}s_${compression:-none}.mcap"
if [[ ! -f "$bag" ]]; then
  echo "writing $bag: ${seconds}s of ${width}x${height} RGB-D at 30 fps, chunks ${compression:-uncompressed}"
  printf '{"out": "%s", "compression": "%s", "chunk_size": 4194304, "bench": {"seconds": %s, "fps": 30, "width": %s, "height": %s}}' \
    "$bag" "$compression" "$seconds" "$width" "$height" >"$work/bench_scenario.json"
  node "$here/tests/fixtures/node/write_mcap.js" "$work/bench_scenario.json"
fi
cat >"$work/bench_map.yaml" <<MAP
rate_hz: 30
leader: {topic: /leader/joint_states}
follower: {topic: /follower/joint_states}
cameras:
  cam: {color: /cam/color, depth: /cam/depth, info: /cam/info}
MAP
echo '{"cameras": {"cam": {"camera_to_world": [[1,0,0,0],[0,1,0,0],[0,0,1,1],[0,0,0,1]]}}}' >"$work/bench_cams.json"
# Raw read: the best of 3 scans (the first also warms the page cache).
best=""
for _ in 1 2 3; do
  json="$("$pmp" ingest rosbag2 "$bag" --list --json)"
  best="$(/usr/bin/python3 -c '
import json, sys
b = json.loads(sys.argv[1])[0]
prev = float(sys.argv[2]) if sys.argv[2] else 1e30
print(min(prev, b["seconds"]))' "$json" "$best")"
done
/usr/bin/python3 -c '
import json, sys
b = json.loads(sys.argv[1])[0]
sec = float(sys.argv[2])
frames = next(t["messages"] for t in b["topics"] if t["topic"] == "/cam/color")
payload = sum(t["bytes"] for t in b["topics"])
print("raw MCAP read: %d colour frames in %.3f s = %.1f frames/s (file %.1f MB = %.0f MB/s, "
      "messages %.1f MB = %.0f MB/s decompressed)" %
      (frames, sec, frames / sec, b["bytes"] / 1e6, b["bytes"] / 1e6 / sec, payload / 1e6,
       payload / 1e6 / sec))' "$json" "$best"
for c in $codecs; do
  ingest_rate "rosbag2 ingest, --rgb-codec $c (steps)" 1 "$work/rosbag2_ds_$c" \
    "$pmp" ingest rosbag2 "$bag" "$work/rosbag2_ds_$c" --map "$work/bench_map.yaml" \
    --cameras "$work/bench_cams.json" --threads 1 --rgb-codec "$c" \
    --report "$work/rosbag2_report_$c.json"
  # Where the episode's time went (summary details: scan of the bag, decoding frames, handing
  # them to the dataset writer); the rest is the writer finishing and committing.
  /usr/bin/python3 -c '
import json, sys
s = json.load(open(sys.argv[1]))
t = next(iter(s["details"].values()))["seconds"]
print("  scan %.2f s, decode %.2f s, write %.2f s, of %.2f s" %
      (t["scan"], t["decode"], t["write"], s["seconds"]))' "$work/rosbag2_report_$c.json"
done
