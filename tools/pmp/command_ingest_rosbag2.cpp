// `pmp ingest rosbag2 BAG OUT --map MAP.yaml` and `pmp ingest rosbag2 BAG --list`: ROS 2 bags
// (ingest/ROSBAG2.md).
#include <algorithm>
#include <climits>
#include <cmath>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "cli.hpp"
#include "ingest_cli.hpp"
#include "pmp/ingest/rosbag2.hpp"

namespace pmp::cli {

namespace {

struct Rosbag2Args {
  std::string bag, out, map, time;
  bool list = false, draft_map = false;
  AlignArgs align;
  IngestCommonArgs common;
};

void print_bag_listing(const ingest::BagListing& b) {
  if (!b.error.empty()) std::fprintf(stderr, "pmp: error: %s\n", b.error.c_str());
  if (b.storage.empty()) return;  // not even opened
  int64_t first = INT64_MAX, last = INT64_MIN;
  for (const auto& t : b.topics)
    if (t.messages > 0) first = std::min(first, t.first_ns), last = std::max(last, t.last_ns);
  std::printf(
      "%s: %s, %zu file(s), %.1f MB, %lld messages over %.1f s (read in %.2f s, %.0f MB/s)\n",
      b.path.c_str(), b.storage.c_str(), b.files.size(), double(b.bytes) / 1e6,
      static_cast<long long>(b.messages), last > first ? double(last - first) * 1e-9 : 0.0,
      b.seconds, b.seconds > 0 ? double(b.bytes) / 1e6 / b.seconds : 0.0);
  std::printf("  %-40s %-36s %8s %9s %s\n", "topic", "type", "messages", "rate Hz",
              "first message");
  for (const auto& t : b.topics)
    std::printf("  %-40s %-36s %8lld %9.2f %s%s\n", t.name.c_str(), t.type.c_str(),
                static_cast<long long>(t.messages), t.rate_hz,
                t.decodable ? "" : "[no definition] ", t.note.c_str());
}

}  // namespace

void register_ingest_rosbag2(CLI::App* ingest) {
  auto* sub = ingest->add_subcommand(
      "rosbag2",
      "ROS 2 bags (MCAP or SQLite) of a leader-follower rig, mapped by a map file "
      "(ingest/ROSBAG2.md); --list shows a bag's topics");
  auto a = std::make_shared<Rosbag2Args>();
  sub->add_option("bag", a->bag,
                  "A bag (folder with metadata.yaml, or an .mcap / .db3 file), or a folder of "
                  "bags (one episode each unless the map cuts them)")
      ->required();
  sub->add_option("out", a->out, "Dataset directory (created; resumed if it exists)");
  sub->add_option("--map", a->map, "Map file: which topic feeds which stream (ingest/ROSBAG2.md)");
  sub->add_flag("--list", a->list,
                "Print each bag's topics, types, message counts, rates and what their first "
                "message holds (sizes, encodings, joint names, TF frames), then exit");
  sub->add_flag("--draft-map", a->draft_map,
                "Print a draft map file for the (first) bag, guessed from its topics' names "
                "and first messages, to check and edit");
  sub->add_option("--time", a->time,
                  "header: the messages' header stamps (capture time, the default); log: when "
                  "the recorder received them")
      ->check(CLI::IsMember({"header", "log"}));
  add_alignment_options(sub, a->align, "the map's, else 30 Hz", "the map's, else 50 ms");
  add_ingest_common_options(sub, a->common);
  set_body(sub, [a] {
    if (a->list || a->draft_map) {
      const auto listings = check(ingest::list_bags(a->bag));
      if (a->draft_map) {
        std::fputs(ingest::draft_map(listings.front()).c_str(), stdout);
        return listings.front().error.empty() ? kExitOk : kExitBadInput;
      }
      if (a->common.json) {
        nlohmann::json j = nlohmann::json::array();
        for (const auto& b : listings) j.push_back(b.to_json());
        std::printf("%s\n", j.dump(2).c_str());
      } else {
        for (const auto& b : listings) print_bag_listing(b);
      }
      for (const auto& b : listings)
        if (!b.error.empty()) return kExitBadInput;
      return kExitOk;
    }
    if (a->out.empty()) throw UsageError("ingest rosbag2: OUT is required (or --list)");
    if (a->map.empty())
      throw UsageError(
          "ingest rosbag2: --map MAP.yaml is required (ingest/ROSBAG2.md; --list shows the "
          "topics to map)");
    ingest::Rosbag2Options options;
    options.input = a->bag;
    options.map_file = a->map;
    options.cameras_file = a->align.cameras;
    options.rate_hz = a->align.rate;
    if (!a->align.reference.empty()) options.reference_camera = a->align.reference;
    if (!a->align.frame_match.empty()) options.latest_frame = a->align.frame_match == "latest";
    if (a->align.tolerance_ms)
      options.tolerance_ns = static_cast<int64_t>(std::llround(*a->align.tolerance_ms * 1e6));
    options.keep_violations = a->align.keep_violations;
    if (!a->time.empty()) options.time_source = a->time;
    options.latency_s = check(ingest::parse_named_seconds(a->align.latency, "--latency"));
    if (!a->common.rgb_codec.empty())
      options.rgb_codec = *formats::codec_from_name(a->common.rgb_codec);
    auto source = check(ingest::make_rosbag2_source(options));
    return run_aligned_ingest_command(*source, a->out, a->common);
  });
}

}  // namespace pmp::cli
