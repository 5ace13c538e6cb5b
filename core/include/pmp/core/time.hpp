// Wall-clock helpers: one stopwatch for timings and one UTC timestamp format.
#pragma once

#include <chrono>
#include <string>

namespace pmp {

/// Measures elapsed wall time on the steady clock from construction or the last restart().
class Stopwatch {
 public:
  using Clock = std::chrono::steady_clock;
  Stopwatch() : start_(Clock::now()) {}
  void restart() { start_ = Clock::now(); }
  double seconds() const { return std::chrono::duration<double>(Clock::now() - start_).count(); }
  double ms() const { return 1000.0 * seconds(); }
  Clock::time_point start() const { return start_; }

 private:
  Clock::time_point start_;
};

/// Milliseconds from `t0` to `t1` (default: now) on the steady clock.
inline double ms_between(
    std::chrono::steady_clock::time_point t0,
    std::chrono::steady_clock::time_point t1 = std::chrono::steady_clock::now()) {
  return std::chrono::duration<double, std::milli>(t1 - t0).count();
}

/// Seconds from `t0` to `t1` (default: now) on the steady clock.
inline double seconds_between(
    std::chrono::steady_clock::time_point t0,
    std::chrono::steady_clock::time_point t1 = std::chrono::steady_clock::now()) {
  return std::chrono::duration<double>(t1 - t0).count();
}

/// The current time as ISO 8601 UTC, e.g. "2026-12-13T08:31:19Z".
std::string utc_now();

}  // namespace pmp
