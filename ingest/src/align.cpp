#include "align.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>

namespace pmp::ingest::align {

std::vector<int64_t> control_grid(int64_t start_ns, int64_t end_ns, double rate_hz) {
  std::vector<int64_t> out;
  if (!(rate_hz > 0) || end_ns < start_ns) return out;
  const double period = 1e9 / rate_hz;
  // Each time from k directly (not by accumulation) so rounding does not drift.
  for (int64_t k = 0;; ++k) {
    const int64_t t =
        start_ns + static_cast<int64_t>(std::llround(static_cast<double>(k) * period));
    if (t > end_ns) break;
    out.push_back(t);
  }
  return out;
}

Bracket bracket(std::span<const int64_t> t_ns, int64_t t) {
  if (t <= t_ns.front()) return {0, 0};
  if (t >= t_ns.back()) return {t_ns.size() - 1, 0};
  // First sample strictly after t; the interval is [i - 1, i].
  const size_t i =
      static_cast<size_t>(std::upper_bound(t_ns.begin(), t_ns.end(), t) - t_ns.begin());
  const int64_t t0 = t_ns[i - 1], t1 = t_ns[i];
  return {i - 1, static_cast<double>(t - t0) / static_cast<double>(t1 - t0)};
}

void interpolate(const Signal& signal, int64_t t, std::span<double> out) {
  const Bracket b = bracket(signal.t_ns, t);
  const double* a = signal.values.data() + b.index * signal.channels;
  if (b.weight == 0) {  // at a sample (or clamped): the sample itself, bit for bit
    std::copy(a, a + signal.channels, out.begin());
    return;
  }
  const double* c = a + signal.channels;
  for (size_t k = 0; k < signal.channels; ++k) out[k] = a[k] + b.weight * (c[k] - a[k]);
}

Pose interpolate_pose_at(const PoseTrack& track, int64_t t) {
  const Bracket b = bracket(track.t_ns, t);
  if (b.weight == 0) return track.poses[b.index];
  return interpolate_pose(track.poses[b.index], track.poses[b.index + 1], b.weight);
}

FrameTimeline analyse_frames(std::span<const int64_t> t_ns, std::span<const uint64_t> content) {
  FrameTimeline out;
  for (size_t i = 0; i < t_ns.size(); ++i) {
    if (!out.kept.empty()) {
      const size_t last = out.kept.back();
      const bool same_time = t_ns[i] == t_ns[last];
      const bool same_content = !content.empty() && content[i] == content[last];
      if (same_time || same_content) {
        ++out.duplicated;
        continue;
      }
    }
    out.kept.push_back(i);
  }
  if (out.kept.size() < 2) return out;
  std::vector<int64_t> gaps;
  gaps.reserve(out.kept.size() - 1);
  for (size_t k = 1; k < out.kept.size(); ++k)
    gaps.push_back(t_ns[out.kept[k]] - t_ns[out.kept[k - 1]]);
  std::vector<int64_t> sorted = gaps;
  std::nth_element(sorted.begin(), sorted.begin() + static_cast<ptrdiff_t>(sorted.size() / 2),
                   sorted.end());
  out.period_ns = static_cast<double>(sorted[sorted.size() / 2]);
  for (int64_t gap : gaps)
    if (static_cast<double>(gap) > 1.5 * out.period_ns)
      out.dropped += std::llround(static_cast<double>(gap) / out.period_ns) - 1;
  return out;
}

std::vector<FrameChoice> match_frames(std::span<const int64_t> frame_t_ns,
                                      std::span<const int64_t> step_t_ns, FrameMatch mode) {
  std::vector<FrameChoice> out(step_t_ns.size());
  if (frame_t_ns.empty()) return out;
  size_t j = 0;  // steps are sorted: the candidate only moves forward
  for (size_t s = 0; s < step_t_ns.size(); ++s) {
    const int64_t t = step_t_ns[s];
    while (j + 1 < frame_t_ns.size() && frame_t_ns[j + 1] <= t) ++j;
    // frame j is the last one at or before t, unless t precedes every frame.
    size_t pick = j;
    if (mode == FrameMatch::kLatest) {
      if (frame_t_ns[j] > t) continue;
    } else if (frame_t_ns[j] < t && j + 1 < frame_t_ns.size() &&
               frame_t_ns[j + 1] - t < t - frame_t_ns[j]) {
      pick = j + 1;
    }
    out[s] = {pick, std::llabs(t - frame_t_ns[pick])};
  }
  return out;
}

ErrorStats error_stats(std::span<const FrameChoice> choices, int64_t tolerance_ns) {
  ErrorStats stats;
  double sum = 0;
  size_t counted = 0;
  for (size_t s = 0; s < choices.size(); ++s) {
    const FrameChoice& c = choices[s];
    if (c.frame == kNoFrame || c.error_ns > tolerance_ns) {
      if (stats.violations++ == 0) stats.first_violation = s;
    }
    if (c.frame == kNoFrame) continue;
    const double ms = static_cast<double>(c.error_ns) * 1e-6;
    sum += ms;
    stats.max_ms = std::max(stats.max_ms, ms);
    ++counted;
  }
  stats.mean_ms = counted ? sum / static_cast<double>(counted) : 0;
  return stats;
}

}  // namespace pmp::ingest::align
