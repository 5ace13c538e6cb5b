// Fixtures of the format tests: deterministic stream content, a writer of episodes with
// metadata, language and cameras, and a check that an episode reads back that content.
#pragma once

#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "pmp/formats/codec.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::formats::fixtures {

namespace fs = std::filesystem;

/// Deterministic, compressible content for steps [0, steps) of a stream.
inline std::vector<uint8_t> content(const StreamSpec& spec, uint64_t seed, int64_t steps) {
  const int64_t n = spec.step_elements() * steps;
  std::vector<uint8_t> out(static_cast<size_t>(n * int64_t(dtype_size(spec.dtype))));
  std::mt19937_64 rng(seed);
  for (int64_t i = 0; i < n; ++i) {
    const double smooth =
        std::sin(double(i) * 0.013 + double(seed % 97)) * 100.0 + double(rng() % 5);
    auto put = [&](auto v) { std::memcpy(out.data() + i * int64_t(sizeof v), &v, sizeof v); };
    switch (spec.dtype) {
      case DType::kUInt8:
        put(uint8_t(int64_t(smooth + 128) & 0xff));
        break;
      case DType::kUInt16:
        put(uint16_t(int64_t(smooth * 50 + 30000) & 0xffff));
        break;
      case DType::kInt16:
        put(int16_t(smooth * 50));
        break;
      case DType::kInt32:
        put(int32_t(smooth * 1e5));
        break;
      case DType::kInt64:
        put(int64_t(smooth * 1e12) + int64_t(i) * 100000000);
        break;
      case DType::kFloat16:
        put(float_to_half(float(smooth / 10)));
        break;
      case DType::kFloat32:
        put(float(smooth / 3));
        break;
      case DType::kFloat64:
        put(smooth / 7);
        break;
    }
  }
  return out;
}

inline StreamSpec spec(std::string name, DType dtype, std::vector<int64_t> shape,
                       Codec codec = Codec::kZstd, Filter filter = Filter::kNone) {
  StreamSpec s;
  s.name = std::move(name);
  s.dtype = dtype;
  s.shape = std::move(shape);
  s.codec = codec;
  s.filter = filter;
  return s;
}

/// Writes episodes with the given step counts; stream content is content(spec, key seed).
inline void write_episodes(const fs::path& path, const std::vector<StreamSpec>& specs,
                           const std::vector<int64_t>& steps, WriterOptions options = {},
                           int first_index = 0, int64_t append_steps_per_call = 3) {
  auto writer = DatasetWriter::open(path, options);
  ASSERT_TRUE(writer.ok()) << writer.status().message;
  std::vector<std::string> names;
  for (const auto& s : specs) {
    ASSERT_TRUE((*writer)->declare_stream(s).ok());
    names.push_back(s.name);
  }
  for (size_t e = 0; e < steps.size(); ++e) {
    const int index = first_index + int(e);
    auto ep = (*writer)->begin_episode("ep" + std::to_string(index), names);
    ASSERT_TRUE(ep.ok()) << ep.status().message;
    std::vector<std::vector<uint8_t>> data;
    for (const auto& s : specs)
      data.push_back(content(s, uint64_t(index) * 1000 + s.name.size(), steps[e]));
    // Append streams interleaved in small step groups, as a recorder would.
    for (int64_t t = 0; t < steps[e]; t += append_steps_per_call) {
      const int64_t n = std::min(append_steps_per_call, steps[e] - t);
      for (size_t k = 0; k < specs.size(); ++k) {
        const auto sb = size_t(specs[k].step_bytes());
        ASSERT_TRUE(
            (*ep)->append(specs[k].name, data[k].data() + size_t(t) * sb, size_t(n) * sb).ok());
      }
    }
    (*ep)->set_metadata({{"index", index}, {"success", index % 2 == 0}});
    (*ep)->set_language({{0, steps[e] / 2, "pick up the cube", "pick", {0.5f, -1.25f}},
                         {steps[e] / 2, steps[e], "place it", "place", {}}});
    (*ep)->set_camera("static",
                      {100, 101, 48, 47.5, 96, 96, "plumb_bob", {0.1, -0.01, 0, 0, 0}, "opencv"});
    Status s = (*ep)->finish();
    ASSERT_TRUE(s.ok()) << s.message;
  }
  Status s = (*writer)->close();
  ASSERT_TRUE(s.ok()) << s.message;
}

inline void expect_content(const Dataset& d, const std::vector<StreamSpec>& specs, int64_t episode,
                           int index) {
  const auto& info = d.episodes()[size_t(episode)];
  for (const auto& s : specs) {
    auto a = d.read_array(episode, s.name);
    ASSERT_TRUE(a.ok()) << a.status().message;
    EXPECT_EQ(a->bytes, content(s, uint64_t(index) * 1000 + s.name.size(), info.num_steps))
        << "episode " << episode << " stream " << s.name;
  }
}

inline void copy_tree(const fs::path& from, const fs::path& to) {
  fs::remove_all(to);
  fs::copy(from, to, fs::copy_options::recursive);
}

inline std::vector<fs::path> files_of(const fs::path& dir) {
  std::vector<fs::path> out;
  for (const auto& f : fs::recursive_directory_iterator(dir))
    if (f.is_regular_file() && f.path().filename() != "LOCK") out.push_back(f.path());
  std::sort(out.begin(), out.end());
  return out;
}

/// The body of a job a crash test kills: writes episodes ep0..ep{n-1} of 20 + i steps, skipping
/// committed ones; any failure exits the (forked) process with a code naming the step.
inline void write_or_exit(const fs::path& path, const std::vector<StreamSpec>& specs, int episodes,
                          const WriterOptions& options) {
  auto w = DatasetWriter::open(path, options);
  if (!w.ok()) _exit(3);
  std::vector<std::string> names;
  for (const auto& s : specs) {
    if (!(*w)->declare_stream(s).ok()) _exit(4);
    names.push_back(s.name);
  }
  for (int i = 0; i < episodes; ++i) {
    const std::string key = "ep" + std::to_string(i);
    if ((*w)->has_episode(key)) continue;
    auto ep = (*w)->begin_episode(key, names);
    if (!ep.ok()) _exit(5);
    const int64_t steps = 20 + i;
    for (const auto& s : specs) {
      const auto bytes = content(s, uint64_t(i) * 1000 + s.name.size(), steps);
      if (!(*ep)->append(s.name, bytes.data(), bytes.size()).ok()) _exit(6);
    }
    if (!(*ep)->finish().ok()) _exit(7);
  }
  if (!(*w)->close().ok()) _exit(8);
}

/// Runs `job` in a forked child and SIGKILLs it after a random delay below `max_us`. True if the
/// kill found the job still running.
inline bool run_and_kill(const std::function<void()>& job, std::mt19937_64& rng, int64_t max_us) {
  const pid_t pid = fork();
  if (pid < 0) return false;
  if (pid == 0) {
    job();
    _exit(0);
  }
  std::this_thread::sleep_for(std::chrono::microseconds(rng() % uint64_t(max_us + 1)));
  ::kill(pid, SIGKILL);
  int status = 0;
  ::waitpid(pid, &status, 0);
  return WIFSIGNALED(status);
}

}  // namespace pmp::formats::fixtures
