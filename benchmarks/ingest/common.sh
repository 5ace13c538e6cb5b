# Shared by the bench_<source>.sh scripts: run one `pmp ingest` with --json and print its rate.
#
#   ingest_rate LABEL CAMERAS OUT PMP_ARGS...
# prints "LABEL: F frames in S s = R frames/s" (CAMERAS > 0 adds camera frames/s: F x CAMERAS)
# from the summary's frames_written and seconds, then the dataset's size.
ingest_rate() {
  local label="$1" cameras="$2" out="$3"
  shift 3
  rm -rf "$out"
  local json
  json="$("$@" --json)"
  /usr/bin/python3 -c '
import json, sys
s = json.loads(sys.argv[1])
f, sec, cams = s["frames_written"], s["seconds"], int(sys.argv[3])
line = "%s: %d frames in %.2f s = %.1f frames/s" % (sys.argv[2], f, sec, f / sec)
if cams > 0:
    line += " (%d cameras: %.1f camera frames/s)" % (cams, f * cams / sec)
print(line)
' "$json" "$label" "$cameras"
  echo "  dataset: $(du -sh "$out" | cut -f1)"
}
