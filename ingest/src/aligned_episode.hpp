// One episode of timestamped streams, aligned to control steps and written: the part of
// teleop-style ingest every recorder format shares (pmp's teleop logs, ROS 2 bags, GELLO
// pickles). A source reads its files into Signals and Cameras (times already on one clock,
// corrected for clock offsets and latencies); align_episode applies the alignment engine
// (align.hpp: window, grid or reference camera, duplicate/drop analysis, frame matching within
// a tolerance) and writes rgb/depth/extrinsics per camera, the per-step signals and
// `timestamp`. Rules: ingest/TELEOP_LOG.md, "Alignment". Private to pmp_ingest.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "align.hpp"
#include "pmp/formats/dataset.hpp"
#include "pmp/ingest/cameras.hpp"
#include "pmp/ingest/driver.hpp"
#include "pmp/ingest/teleop.hpp"

namespace pmp::ingest::aligned {

struct Options {
  double rate_hz = 30;           ///< control rate, Hz, when reference_camera is empty
  std::string reference_camera;  ///< one step per kept frame of this camera
  bool latest_frame = false;     ///< latest-before instead of nearest
  int64_t tolerance_ns = 50'000'000;
  bool keep_violations = false;
};

/// A sampled signal, linearly interpolated at each step and written as float32 into `stream`
/// (signals of one stream are concatenated in the order they are given).
struct Signal {
  std::string stream;  ///< "actions", "state", or another stream's name
  std::string origin;  ///< the file or topic, for messages
  align::Signal signal;
};

/// A camera: frame capture times and how to decode a frame and pose it.
struct Camera {
  std::string name;
  int width = 0, height = 0;  ///< pixels
  bool depth = false;         ///< writes depth/<name>
  std::vector<int64_t> t_ns;  ///< capture time of every frame, ns, non-decreasing
  /// One fingerprint per frame (e.g. a hash of the encoded image) or empty: an equal
  /// consecutive fingerprint marks a duplicate frame.
  std::vector<uint64_t> content;
  std::string origin;  ///< the frame index file or topic, for messages
  formats::Intrinsics intrinsics;
  bool undistorted = false;  ///< reported in the alignment facts
  /// Decodes frame i: rgb CV_8UC3 RGB [height, width, 3]; with depth, depth CV_32FC1 metres
  /// [height, width] (0: no measurement).
  std::function<Status(size_t frame, cv::Mat& rgb, cv::Mat& depth)> load;
  /// Camera-to-world pose (OpenCV axes) of frame i, captured at t_ns.
  std::function<pmp::Result<Pose>(size_t frame, int64_t t_ns)> pose;
};

struct Episode {
  std::string origin;  ///< the episode folder or bag, prefixed to messages
  std::vector<Signal> signals;
  /// Other timed inputs that bound the common window (e.g. an end-effector pose track):
  /// origin and times.
  std::vector<std::pair<std::string, std::vector<int64_t>>> bounds;
  std::vector<Camera> cameras;
};

/// What aligning found, per camera (in Episode::cameras order).
struct CameraFacts {
  align::FrameTimeline timeline;
  align::ErrorStats stats;
};

struct Aligned {
  std::vector<int64_t> steps;  ///< step times, ns
  std::vector<CameraFacts> cameras;
  nlohmann::json alignment = nlohmann::json::object();  ///< camera -> facts (TELEOP_LOG.md)
  std::vector<std::string> warnings;
  /// Wall seconds in this thread decoding frames (Camera::load) and handing steps to the
  /// writer (EpisodeWriter::append: encoding, or waiting for its encoder threads).
  double decode_s = 0, write_s = 0;
};

/// Aligns and writes one episode (every camera's rgb/<name>, depth/<name>, extrinsics/<name>,
/// every signal stream, timestamp) and sets the cameras' intrinsics. Errors start with
/// episode.origin: no overlap, no step, a tolerance violation (unless keep_violations), a frame
/// that fails to decode.
pmp::Result<Aligned> align_episode(const Episode& episode, const Options& options,
                                   formats::EpisodeWriter& out);

/// Per-camera alignment totals over the episodes of a run, added to by concurrent convert()s.
class Totals {
 public:
  /// Adds an episode's facts.
  void add(const Episode& episode, const Aligned& aligned);
  /// Camera name -> totals so far.
  std::map<std::string, TeleopCameraTotals> get() const;

 private:
  mutable std::mutex mutex_;
  std::map<std::string, TeleopCameraTotals> totals_;
};

/// Appends a camera's stream declarations: rgb/<name> uint8 [height, width, 3] in `codec`,
/// with depth depth/<name> float32 [height, width] metres, and extrinsics/<name> float32
/// [4, 4]; `attrs` (e.g. the source topic) go to rgb, `depth_attrs` to depth.
void add_camera_streams(std::vector<formats::StreamSpec>& specs, const std::string& name, int width,
                        int height, bool depth, formats::Codec codec,
                        const nlohmann::json& attrs = nlohmann::json::object(),
                        const nlohmann::json& depth_attrs = nlohmann::json::object());

/// The `timestamp` stream: int64 nanoseconds per step, delta-filtered.
formats::StreamSpec timestamp_stream();

/// Attributes of the alignment options, for a source's attrs().
nlohmann::json options_json(const Options& options);

/// Undistortion of images of a camera with distortion (OpenCV plumb_bob coefficients): maps
/// built once with the same K, so the result is a pinhole image with K.
struct Undistortion {
  cv::Mat map_x, map_y;  ///< CV_32FC1; empty: nothing to do
  /// Builds the maps if `params` has non-zero distortion coefficients; returns whether it did.
  bool init(const CameraParams& params, int width, int height);
  bool empty() const { return map_x.empty(); }
  /// Colour bilinear; depth nearest-neighbour, so that no depth appears that the sensor did
  /// not measure (pixels mapped from outside the image are 0).
  void colour(cv::Mat& image) const;
  void depth(cv::Mat& image) const;
};

}  // namespace pmp::ingest::aligned
