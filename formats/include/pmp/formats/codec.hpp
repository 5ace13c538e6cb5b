// Encoding of one stream column of a chunk: filter, then codec. Used by the writer and
// reader, and exposed for benchmarks and the fuzzer.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "pmp/core/status.hpp"
#include "pmp/formats/types.hpp"

namespace pmp::formats {

/// CRC32C (Castagnoli) of `data`, continuing from `crc` (0 to start). Uses SSE4.2 when the
/// CPU has it.
uint32_t crc32c(const void* data, size_t size, uint32_t crc = 0);

/// Encodes `steps` steps of raw data of a stream (`raw.size() == steps * spec.step_bytes()`).
Result<std::vector<uint8_t>> encode_block(const StreamSpec& spec, std::span<const uint8_t> raw,
                                          int64_t steps);
/// Decodes stored bytes into `out` (exactly steps * step_bytes bytes). Fails, never crashes,
/// on any malformed input.
Status decode_block(const StreamSpec& spec, std::span<const uint8_t> stored, int64_t steps,
                    std::span<uint8_t> out);

/// Filters alone (in place / into out), exposed for tests and benchmarks.
void apply_filter(Filter filter, size_t elem_size, std::span<const uint8_t> in,
                  std::span<uint8_t> out);
void undo_filter(Filter filter, size_t elem_size, std::span<const uint8_t> in,
                 std::span<uint8_t> out);

/// IEEE half <-> float conversions (round to nearest even).
float half_to_float(uint16_t h);
uint16_t float_to_half(float f);

}  // namespace pmp::formats
