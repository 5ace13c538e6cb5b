// Dataset identity (identity.hpp): a fingerprint of one version's manifest, and its record.
#include "pmp/formats/identity.hpp"

#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string_view>

#include "pmp/core/json_reader.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

namespace {

using nlohmann::json;

/// FNV-1a over `s`, then a separator byte, so that ("ab", "c") and ("a", "bc") differ. The
/// fingerprints stored in existing checkpoints depend on this exact sequence.
void fnv(uint64_t& h, std::string_view s) {
  for (const unsigned char c : s) {
    h ^= c;
    h *= 1099511628211ull;
  }
  h ^= 0xff;
  h *= 1099511628211ull;
}

std::string compact_or_empty(const json& j) { return j.is_null() ? "" : j.dump(); }

json parsed_or_null(const std::string& text) { return text.empty() ? json() : json::parse(text); }

}  // namespace

DatasetIdentity dataset_identity(const Dataset& ds) {
  const auto& m = ds.manifest();
  uint64_t h = 1469598103934665603ull;
  for (const auto& [name, s] : m.streams) {
    fnv(h, name);
    fnv(h, dtype_name(s.dtype));
    for (const int64_t d : s.shape) fnv(h, std::to_string(d));
  }
  for (const auto& e : m.episodes) {
    fnv(h, e.key);
    fnv(h, std::to_string(e.num_steps));
    for (const auto& [stream, blocks] : e.blocks) {
      fnv(h, stream);
      for (const auto& b : blocks) fnv(h, std::to_string(b.crc32c));
    }
  }
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(h));
  const json& attrs = m.attrs;
  const auto attr = [&](const char* k) -> json {
    return attrs.is_object() && attrs.contains(k) ? attrs[k] : json(nullptr);
  };
  DatasetIdentity d;
  d.path = std::filesystem::absolute(ds.path()).lexically_normal().string();
  const json uuid = attr("uuid");
  d.uuid = uuid.is_null() ? "" : uuid.is_string() ? uuid.get<std::string>() : uuid.dump();
  d.version = m.version;
  d.fingerprint = hex;
  d.episodes = int64_t(m.episodes.size());
  d.steps = ds.total_steps();
  d.source_json = compact_or_empty(attr("source"));
  d.ingest_json = compact_or_empty(attr("ingest"));
  return d;
}

std::string dataset_mismatch(const DatasetIdentity& saved, const DatasetIdentity& current) {
  if (!saved.uuid.empty() && !current.uuid.empty() && saved.uuid != current.uuid)
    return "dataset uuid " + current.uuid + " is not the run's " + saved.uuid;
  if (saved.fingerprint != current.fingerprint)
    return "dataset content differs from the one the run trained on (fingerprint " +
           current.fingerprint + ", run: " + saved.fingerprint + ", version " +
           std::to_string(current.version) + " vs " + std::to_string(saved.version) + ", " +
           std::to_string(current.episodes) + " vs " + std::to_string(saved.episodes) +
           " episodes; run dataset " + saved.path + ")";
  return {};
}

json to_json(const DatasetIdentity& d) {
  return {{"path", d.path},
          {"uuid", d.uuid.empty() ? json(nullptr) : json(d.uuid)},
          {"version", d.version},
          {"fingerprint", d.fingerprint},
          {"episodes", d.episodes},
          {"steps", d.steps},
          {"source", parsed_or_null(d.source_json)},
          {"attrs_ingest", parsed_or_null(d.ingest_json)}};
}

DatasetIdentity dataset_identity_from_json(const json& j) {
  DatasetIdentity d;
  if (j.is_null()) return d;
  try {
    fields::ObjectReader r(j, "dataset");
    r.read("path", d.path);
    if (const json* u = r.find("uuid")) d.uuid = u->is_string() ? u->get<std::string>() : u->dump();
    r.read("version", d.version);
    r.read("fingerprint", d.fingerprint);
    r.read("episodes", d.episodes);
    r.read("steps", d.steps);
    if (const json* s = r.find("source")) d.source_json = compact_or_empty(*s);
    if (const json* a = r.find("attrs_ingest")) d.ingest_json = compact_or_empty(*a);
  } catch (const fields::FieldError& e) {
    throw std::invalid_argument(e.what());
  }
  return d;
}

}  // namespace pmp::formats
