// Time alignment of teleoperation streams (ingest/TELEOP_LOG.md, "Alignment"): control-step
// grids, linear and slerp interpolation of sampled signals, frame timelines (duplicated and
// dropped frames) and frame matching within a tolerance. Private to pmp_ingest; pure functions
// of their inputs, so they are tested on their own (tests/ingest/teleop_test.cpp).
//
// All times are int64 nanoseconds on one clock (the robot's, after clock offsets and latencies
// have been applied by the caller).
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <vector>

#include "pmp/ingest/pose.hpp"

namespace pmp::ingest::align {

/// How a camera frame is chosen for a control step at time t.
enum class FrameMatch {
  kNearest,  ///< the frame whose capture time is closest to t (ties: the earlier)
  kLatest,   ///< the last frame captured at or before t (what a policy could have seen)
};

/// Control-step times start + round(k * 1e9 / rate_hz) for k = 0, 1, ... while <= end.
/// Empty if end < start or rate_hz <= 0.
std::vector<int64_t> control_grid(int64_t start_ns, int64_t end_ns, double rate_hz);

/// A sampled multi-channel signal: times strictly increasing, `values` row-major
/// [times.size(), channels].
struct Signal {
  std::vector<int64_t> t_ns;
  std::vector<double> values;
  size_t channels = 0;

  size_t size() const { return t_ns.size(); }
};

/// Index i of the sample interval [t_i, t_{i+1}] holding t (clamped to the ends) and the weight
/// w in [0, 1] of sample i+1: value = (1 - w) v_i + w v_{i+1}. Requires at least one time.
struct Bracket {
  size_t index = 0;
  double weight = 0;
};
Bracket bracket(std::span<const int64_t> t_ns, int64_t t);

/// Linear interpolation of `signal` at t into `out` (signal.channels values); clamps outside
/// the sampled range. Exact (bit for bit) at a sample time.
void interpolate(const Signal& signal, int64_t t, std::span<double> out);

/// A pose track: poses (end-effector to base) at strictly increasing times.
struct PoseTrack {
  std::vector<int64_t> t_ns;
  std::vector<Pose> poses;
};

/// The pose at t: translation linear, rotation by slerp between the bracketing samples
/// (interpolate_pose); clamps outside the sampled range.
Pose interpolate_pose_at(const PoseTrack& track, int64_t t);

/// What a camera's frame times say about the recording.
struct FrameTimeline {
  /// Indices of the frames used for matching, in time order: a frame whose time equals the
  /// previous kept frame's, or whose content equals it, is a duplicate and left out (a
  /// recorder that repeats the last image for a missing one gives it a new time but the old
  /// capture).
  std::vector<size_t> kept;
  int64_t duplicated = 0;  ///< frames left out as duplicates
  /// Frames missing: for each gap between kept frames longer than 1.5 median periods,
  /// round(gap / period) - 1.
  int64_t dropped = 0;
  double period_ns = 0;  ///< median gap between kept frames (0 with fewer than 2)
};

/// Analyses frame times (non-decreasing; the caller checks). `content` holds one fingerprint
/// per frame (e.g. a hash of the image file) or is empty; equal consecutive fingerprints mark
/// a duplicate.
FrameTimeline analyse_frames(std::span<const int64_t> t_ns, std::span<const uint64_t> content);

inline constexpr size_t kNoFrame = std::numeric_limits<size_t>::max();

/// One control step's chosen frame.
struct FrameChoice {
  size_t frame = kNoFrame;  ///< index into the matched times, kNoFrame if none qualifies
  int64_t error_ns = 0;     ///< |t - frame time|; 0 without a frame
};

/// Chooses a frame from `frame_t_ns` (sorted, strictly increasing) for each step time (sorted).
/// kLatest gives kNoFrame for a step before the first frame.
std::vector<FrameChoice> match_frames(std::span<const int64_t> frame_t_ns,
                                      std::span<const int64_t> step_t_ns, FrameMatch mode);

/// Alignment error statistics of one camera over an episode.
struct ErrorStats {
  double mean_ms = 0, max_ms = 0;
  int64_t violations = 0;             ///< steps with no frame or an error above the tolerance
  size_t first_violation = kNoFrame;  ///< step index of the first violation
};
ErrorStats error_stats(std::span<const FrameChoice> choices, int64_t tolerance_ns);

}  // namespace pmp::ingest::align
