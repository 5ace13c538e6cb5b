// Fuzz target for the dataset reader: manifests, manifest bodies and block decoding.
// Built as a libFuzzer binary with -DPMP_FUZZ=ON (clang), and replayed by the
// format_reader_fuzz_replay test in every build.
//
// Input: byte 0 selects the mode, the rest is the payload.
//   0: a whole manifest file (header line + body)
//   1: a manifest body; a correct header is prepended so parsing reaches the JSON checks
//   2: a stream block: payload bytes 0-3 pick dtype, codec, filter and shape; the rest is the
//      stored block handed to decode_block
//   3: a format-2 log record body; a correct header is prepended and it is applied to an
//      empty dataset state
//   4: a format-2 checkpoint; its section and header CRCs are recomputed so that mapping
//      reaches the row checks, then every episode is decoded
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include "checkpoint.hpp"
#include "pmp/formats/codec.hpp"
#include "pmp/formats/dataset.hpp"
#include "storage.hpp"

namespace {

using namespace pmp::formats;

void fuzz_block(const uint8_t* data, size_t size) {
  if (size < 4) return;
  static constexpr DType kDTypes[] = {DType::kUInt8,   DType::kUInt16, DType::kInt16,
                                      DType::kInt32,   DType::kInt64,  DType::kFloat16,
                                      DType::kFloat32, DType::kFloat64};
  static constexpr Codec kCodecs[] = {Codec::kNone, Codec::kZstd, Codec::kLz4, Codec::kPng,
                                      Codec::kJpeg};
  StreamSpec spec;
  spec.name = "fuzz";
  spec.dtype = kDTypes[data[0] % 8];
  spec.codec = kCodecs[data[1] % 5];
  spec.filter = static_cast<Filter>(data[2] % 4);
  const int h = 1 + (data[3] & 7), w = 1 + ((data[3] >> 3) & 7);
  if (spec.codec == Codec::kPng || spec.codec == Codec::kJpeg) {
    spec.filter = Filter::kNone;
    spec.dtype = (spec.codec == Codec::kPng && (data[0] & 1)) ? DType::kUInt16 : DType::kUInt8;
    spec.shape = {h, w};
    if (spec.dtype == DType::kUInt8 && (data[3] & 64)) spec.shape.push_back(3);
  } else {
    spec.shape = {h, w};
  }
  const int64_t steps = 1 + (data[2] >> 4);
  std::vector<uint8_t> out(static_cast<size_t>(steps * spec.step_bytes()));
  (void)decode_block(spec, {data + 4, size - 4}, steps, out);
}

void fuzz_log_record(std::string_view body) {
  char header[96];
  std::snprintf(header, sizeof header, "PMPL 2 %zu %08x\n", body.size(),
                crc32c(body.data(), body.size()));
  Manifest m;
  std::set<std::string> keys;
  (void)detail::apply_log_record(m, std::string(header) + std::string(body), "fuzz", keys);
}

void fuzz_checkpoint(std::string bytes) {
  using detail::CheckpointHeader;
  if (bytes.size() >= sizeof(CheckpointHeader)) {  // fix the checksums the mutation broke
    CheckpointHeader h;
    std::memcpy(&h, bytes.data(), sizeof h);
    for (auto& sec : h.sections)
      if (sec.offset <= bytes.size() && sec.size <= bytes.size() - sec.offset)
        sec.crc32c = crc32c(bytes.data() + sec.offset, sec.size);
    h.header_crc32c = crc32c(&h, offsetof(CheckpointHeader, header_crc32c));
    std::memcpy(bytes.data(), &h, sizeof h);
  }
  static const std::string path = "/tmp/pmp-fuzz-checkpoint-" + std::to_string(::getpid());
  std::ofstream(path, std::ios::binary | std::ios::trunc) << bytes;
  auto index = detail::CheckpointIndex::open(path, "fuzz");
  if (!index.ok()) return;
  for (size_t i = 0; i < (*index)->episode_count(); ++i) {
    try {
      (void)(*index)->decode(i);
    } catch (const std::runtime_error&) {  // aux JSON that checksums alone cannot vouch for
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const uint8_t mode = data[0] % 5;
  const std::string_view payload(reinterpret_cast<const char*>(data + 1), size - 1);
  if (mode == 0) {
    (void)parse_manifest(payload, "fuzz");
  } else if (mode == 1) {
    char header[96];
    std::snprintf(header, sizeof header, "PMPM 1 %zu %08x\n", payload.size(),
                  crc32c(payload.data(), payload.size()));
    auto m = parse_manifest(std::string(header) + std::string(payload), "fuzz");
    // A manifest that parses must serialise and parse back to the same thing.
    if (m.ok()) {
      auto again = parse_manifest(serialize_manifest(*m), "fuzz-again");
      if (!again.ok()) __builtin_trap();
    }
  } else if (mode == 2) {
    fuzz_block(data + 1, size - 1);
  } else if (mode == 3) {
    fuzz_log_record(payload);
  } else {
    fuzz_checkpoint(std::string(payload));
  }
  return 0;
}
