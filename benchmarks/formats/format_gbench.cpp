// pmp_format_gbench: the cases of `pmp bench format` as Google Benchmark benchmarks, for
// repetitions, filtering (--benchmark_filter=read/depth) and comparison tooling.
//
// Raw bytes per case come from PMP_GBENCH_MIB (default 16 MiB); datasets live in a temporary
// directory removed at exit. Bytes/s are of raw (uncompressed) bytes.
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <random>
#include <string>

#include "formats/format_bench.hpp"

namespace {

namespace fs = std::filesystem;
using pmp::bench::BenchData;
using pmp::bench::CodecCase;
using pmp::bench::DataKind;

uint64_t case_bytes() {
  const char* env = std::getenv("PMP_GBENCH_MIB");
  const double mib = env ? std::atof(env) : 16.0;
  return static_cast<uint64_t>((mib > 0 ? mib : 16.0) * (1 << 20));
}

/// Frames and datasets, made on first use and shared by every benchmark.
struct Fixture {
  fs::path dir;
  std::map<DataKind, BenchData> data;
  std::map<std::string, std::shared_ptr<pmp::formats::Dataset>> datasets;  // by case name

  Fixture() {
    std::random_device rd;
    dir = fs::temp_directory_path() /
          ("pmp-format-gbench-" + std::to_string(::getpid()) + "-" + std::to_string(rd()));
    fs::create_directories(dir);
    const std::vector<DataKind> kinds(std::begin(pmp::bench::kAllDataKinds),
                                      std::end(pmp::bench::kAllDataKinds));
    auto made = pmp::bench::make_bench_data(kinds, case_bytes(), 96, 96, 100, 1);
    for (auto& d : made) data.emplace(d.kind, std::move(d));
  }
  ~Fixture() {
    datasets.clear();
    std::error_code ec;
    fs::remove_all(dir, ec);
  }

  /// The dataset of a case, written once.
  const pmp::formats::Dataset* dataset(DataKind kind, const CodecCase& codec,
                                       benchmark::State& state) {
    const std::string name = std::string(pmp::bench::data_kind_name(kind)) + "-" + codec.label;
    auto it = datasets.find(name);
    if (it != datasets.end()) return it->second.get();
    const fs::path path = dir / name;
    if (auto s = pmp::bench::write_bench_dataset(data.at(kind), codec, path); !s.ok()) {
      state.SkipWithError(s.message.c_str());
      return nullptr;
    }
    auto opened = pmp::formats::Dataset::open(path);
    if (!opened.ok()) {
      state.SkipWithError(opened.status().message.c_str());
      return nullptr;
    }
    return datasets.emplace(name, *opened).first->second.get();
  }
};

Fixture& fixture() {
  static Fixture f;
  return f;
}

std::string stream_of(DataKind kind) {
  return std::string(pmp::bench::data_kind_name(kind)) + "/bench";
}

void BM_Memcpy(benchmark::State& state) {
  const auto bytes = static_cast<size_t>(case_bytes());
  std::vector<uint8_t> src(bytes, 0x5A), dst(bytes, 0);
  for (auto _ : state) {
    std::memcpy(dst.data(), src.data(), bytes);
    benchmark::DoNotOptimize(dst.data());
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(int64_t(state.iterations()) * int64_t(bytes));
}

void BM_Write(benchmark::State& state, DataKind kind, CodecCase codec) {
  const BenchData& data = fixture().data.at(kind);
  const fs::path path = fixture().dir / ("write-" + codec.label);
  for (auto _ : state) {
    state.PauseTiming();
    std::error_code ec;
    fs::remove_all(path, ec);
    state.ResumeTiming();
    if (auto s = pmp::bench::write_bench_dataset(data, codec, path); !s.ok()) {
      state.SkipWithError(s.message.c_str());
      break;
    }
  }
  std::error_code ec;
  fs::remove_all(path, ec);
  state.SetBytesProcessed(int64_t(state.iterations()) * int64_t(data.bytes.size()));
}

void BM_Read(benchmark::State& state, DataKind kind, CodecCase codec) {
  const auto* ds = fixture().dataset(kind, codec, state);
  if (!ds) return;
  const std::string stream = stream_of(kind);
  std::vector<uint8_t> buffer;
  uint64_t bytes = 0;
  for (auto _ : state) {
    auto n = pmp::bench::read_all_episodes(*ds, stream, buffer);
    if (!n.ok()) {
      state.SkipWithError(n.status().message.c_str());
      break;
    }
    bytes += *n;
  }
  state.SetBytesProcessed(int64_t(bytes));
  state.counters["ratio"] = pmp::bench::compression_ratio(ds->manifest(), stream);
}

void BM_ZstdDecompress(benchmark::State& state, CodecCase codec) {
  const auto* ds = fixture().dataset(DataKind::kDepth, codec, state);
  if (!ds) return;
  auto blocks = pmp::bench::read_stored_blocks(*ds, stream_of(DataKind::kDepth));
  if (!blocks.ok()) {
    state.SkipWithError(blocks.status().message.c_str());
    return;
  }
  std::vector<uint8_t> buffer;
  uint64_t bytes = 0;
  for (auto _ : state) {
    auto n = pmp::bench::zstd_decompress_all(*blocks, buffer);
    if (!n.ok()) {
      state.SkipWithError(n.status().message.c_str());
      break;
    }
    bytes += *n;
  }
  state.SetBytesProcessed(int64_t(bytes));
}

void register_all() {
  benchmark::RegisterBenchmark("memcpy", BM_Memcpy);
  for (DataKind kind : pmp::bench::kAllDataKinds) {
    const std::string k(pmp::bench::data_kind_name(kind));
    for (const CodecCase& codec : pmp::bench::codec_cases(kind)) {
      // Real time: the write includes fsync, which the process does not spend CPU on.
      benchmark::RegisterBenchmark(("write/" + k + "/" + codec.label).c_str(), BM_Write, kind,
                                   codec)
          ->UseRealTime()
          ->Unit(benchmark::kMillisecond);
      benchmark::RegisterBenchmark(("read/" + k + "/" + codec.label).c_str(), BM_Read, kind, codec)
          ->Unit(benchmark::kMillisecond);
      if (kind == DataKind::kDepth && codec.codec == pmp::formats::Codec::kZstd)
        benchmark::RegisterBenchmark(("zstd_decompress/depth/" + codec.label).c_str(),
                                     BM_ZstdDecompress, codec)
            ->Unit(benchmark::kMillisecond);
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  register_all();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
