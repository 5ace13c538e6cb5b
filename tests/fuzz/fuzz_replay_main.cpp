// Replays the fuzz target without libFuzzer (any compiler): seeds made from a real dataset,
// then deterministic random mutations of them. Exit 0 unless the target crashes or an
// AddressSanitizer/UBSan check fires. Usage: fuzz_replay [iterations]
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "checkpoint.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/formats/dataset.hpp"
#include "storage.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);

namespace {
using namespace pmp::formats;

std::vector<std::vector<uint8_t>> make_seeds() {
  std::vector<std::vector<uint8_t>> seeds;
  Manifest m;
  m.version = 1;
  m.files = {"v00000001-0123abcd-0000.pmpd"};
  StreamSpec actions{"actions", DType::kFloat32, {3}};
  StreamSpec rgb{"rgb/cam", DType::kUInt8, {2, 2, 3}, Codec::kPng};
  m.streams = {{"actions", actions}, {"rgb/cam", rgb}};
  EpisodeInfo e;
  e.key = "ep0";
  e.num_steps = 4;
  e.metadata = {{"success", true}};
  e.cameras["cam"] = {10, 10, 1, 1, 2, 2, "none", {}, "opencv"};
  e.language = {{0, 4, "do it", "task", {0.5f}}};
  e.blocks["actions"] = {{0, 16, 20, 48, 0, 4, 1234}};
  e.blocks["rgb/cam"] = {{0, 36, 50, 48, 0, 4, 99}};
  m.episodes.push_back(e);
  const std::string text = serialize_manifest(m);
  seeds.push_back({0});
  seeds.back().insert(seeds.back().end(), text.begin(), text.end());
  seeds.push_back({1});
  seeds.back().insert(seeds.back().end(), text.begin() + long(text.find('\n')) + 1, text.end());
  {  // Format 2: the same state as one log record (body only) and as a checkpoint.
    Manifest next = m;
    next.version = 1;
    detail::CommitDelta delta;
    delta.streams = {"actions", "rgb/cam"};
    const std::string record = detail::serialize_log_record(next, delta);
    seeds.push_back({3});
    seeds.back().insert(seeds.back().end(), record.begin() + long(record.find('\n')) + 1,
                        record.end());
    detail::CheckpointBuilder builder(m);
    builder.add_table(m.episodes);
    const std::string checkpoint = builder.finish();
    seeds.push_back({4});
    seeds.back().insert(seeds.back().end(), checkpoint.begin(), checkpoint.end());
  }
  // Valid encoded blocks for every codec.
  for (int codec = 0; codec < 5; ++codec) {
    StreamSpec s{"fuzz", DType::kUInt8, {3, 3}, static_cast<Codec>(codec)};
    std::vector<uint8_t> raw(2 * 9);
    for (size_t i = 0; i < raw.size(); ++i) raw[i] = uint8_t(i * 13);
    auto enc = encode_block(s, raw, 2);
    if (!enc.ok()) continue;
    // mode 2, dtype uint8, codec, filter none with steps nibble 1 (2 steps), shape 3x3.
    std::vector<uint8_t> seed = {2, 0, uint8_t(codec), uint8_t(1 << 4), uint8_t(2 | (2 << 3))};
    seed.insert(seed.end(), enc->begin(), enc->end());
    seeds.push_back(std::move(seed));
  }
  return seeds;
}
}  // namespace

int main(int argc, char** argv) {
  const long iterations = argc > 1 ? std::atol(argv[1]) : 20000;
  const auto seeds = make_seeds();
  std::mt19937_64 rng(12345);
  for (const auto& s : seeds) LLVMFuzzerTestOneInput(s.data(), s.size());
  for (long i = 0; i < iterations; ++i) {
    std::vector<uint8_t> input = seeds[rng() % seeds.size()];
    const int edits = 1 + int(rng() % 8);
    for (int k = 0; k < edits && !input.empty(); ++k) {
      const size_t at = 1 + rng() % std::max<size_t>(1, input.size() - 1);
      switch (rng() % 4) {
        case 0:
          if (at < input.size()) input[at] ^= uint8_t(1u << (rng() % 8));
          break;
        case 1:
          if (at < input.size()) input[at] = uint8_t(rng());
          break;
        case 2:
          input.resize(at);
          break;
        case 3:
          input.insert(input.begin() + long(std::min(at, input.size())), uint8_t(rng()));
          break;
      }
    }
    LLVMFuzzerTestOneInput(input.data(), input.size());
  }
  std::printf("replayed %ld mutated inputs from %zu seeds\n", iterations, seeds.size());
  return 0;
}
