// The streaming-reader benchmark behind `pmp bench loader`: samples/s and MB/s of batches of
// CALVIN-shaped samples (static 200x200 and gripper 84x84 cameras, RGB + point maps, state,
// action chunk 10) with 1 and 2 worker threads, with stored point maps and with point maps
// computed on the fly from depth, next to a baseline measured in the same run: a map-style
// loader that reads every sample on its own with Dataset::read_array in random order on one
// thread (what a __getitem__-per-sample loader over chunked files does), and CALVIN's own way
// of loading (one .npz per frame, np.load per frame of a sample's window; run with Debian's
// /usr/bin/python3 and NumPy by benchmarks/datasets/calvin_npz_baseline.py).
//
// MB = 10^6 bytes, of the batch tensors delivered.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"

namespace pmp::bench {

struct LoaderBenchOptions {
  int batch = 128;
  std::vector<int> workers = {1, 2};
  int batches = 12;                          ///< timed batches per case, after one warm-up batch
  bool stored = true, on_the_fly = true;     ///< which point-map sources to run
  int episodes = 16;                         ///< of the generated dataset
  int episode_steps = 48;                    ///< steps per episode (episode i: + i % 3)
  int static_size = 200, gripper_size = 84;  ///< square images, pixels
  int action_chunk = 10;
  std::string rgb_codec = "png";  ///< codec of rgb/<cam>: "png" (what ingest writes), "lz4", "zstd"
  int64_t cache_bytes = 128ll << 20;  ///< the loader's decoded-chunk cache
  int baseline_samples = 256;         ///< samples timed for the baseline
  /// Run the CALVIN per-frame npz baseline (skipped with a note when the script or
  /// /usr/bin/python3 with NumPy is missing).
  bool calvin_baseline = true;
  double target_samples_per_s = 2000;
  std::filesystem::path dir;  ///< where the dataset goes; empty: a temporary directory
  std::function<void(const std::string&)> progress;
};

struct LoaderBenchCase {
  std::string pointmaps;  ///< "stored" or "on_the_fly"
  int workers = 0;
  int64_t samples = 0;
  double seconds = 0;
  double batch_bytes = 0;    ///< tensor bytes delivered
  double decoded_bytes = 0;  ///< raw bytes of blocks decoded
  double cache_hit_rate = 0;
  double cpu_seconds = 0;  ///< process CPU time (all threads) during the timed batches
  double samples_per_s() const { return seconds > 0 ? double(samples) / seconds : 0; }
  double mb_per_s() const { return seconds > 0 ? batch_bytes / seconds / 1e6 : 0; }
  /// CPU milliseconds per sample: on a shared, noisy machine the figure that does not depend
  /// on what else runs.
  double cpu_ms_per_sample() const { return samples > 0 ? 1e3 * cpu_seconds / double(samples) : 0; }
};

struct LoaderBenchReport {
  int batch = 0;
  std::string rgb_codec;
  int episodes = 0;
  int64_t samples_per_epoch = 0;
  double dataset_raw_bytes = 0, dataset_stored_bytes = 0, sample_bytes = 0;
  double cache_bytes = 0;
  double baseline_samples_per_s = 0;
  /// CALVIN-style npz loading: samples/s reading only the observation frame (window 1) and
  /// reading the whole window of observation + action chunk (window = action_chunk), as
  /// CALVIN's dataset does; 0 when not run (calvin_note says why).
  double calvin_frame_samples_per_s = 0, calvin_window_samples_per_s = 0;
  int calvin_window = 0;
  std::string calvin_note;
  double target_samples_per_s = 0;
  int cores = 0;  ///< std::thread::hardware_concurrency()
  std::vector<LoaderBenchCase> cases;

  const LoaderBenchCase* best() const;
  bool passed() const;  ///< the best case reaches the target
  nlohmann::json to_json() const;
  std::string table() const;
};

pmp::Result<LoaderBenchReport> run_loader_bench(const LoaderBenchOptions& options = {});

}  // namespace pmp::bench
