// Point maps from depth (design/MODEL.md §1): one 3-D point per pixel, in the world frame, the
// robot base frame or the camera frame, plus the resizing that keeps depth, point maps, RGB
// and intrinsics aligned.
//
// Pixel convention: pixel (u, v) is column u, row v, and its coordinate is the integer index
// (the pixel centre is at (u, v), as the synthetic generator and OpenCV's calibration use).
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "pmp/core/geometry.hpp"
#include "pmp/formats/dataset.hpp"

namespace pmp::preprocess {

struct UnprojectOptions {
  float min_depth = 0.0f;  ///< metres; pixels with z < min_depth are invalid
  float max_depth = std::numeric_limits<float>::infinity();  ///< metres; z > max_depth invalid
  std::optional<Box3> box;  ///< if set, points outside it (output frame) are invalid
  /// If set, applied after camera_to_world: p_out = output_transform * camera_to_world * p_cam
  /// (e.g. world -> robot base).
  std::optional<Pose> output_transform;
  float depth_scale = 1.0f;  ///< metres per unit, for uint16 depth
};

/// Which output element type unproject_depth writes.
enum class PointDType { kFloat32, kFloat16 };

/// Unprojects one depth frame.
///
/// depth: [H, W] planar z (not ray length), row-major; float32 metres or uint16 units of
///   options.depth_scale metres. H, W = intrinsics.height, intrinsics.width.
/// camera_to_world: the camera pose, row-major 4x4. Its camera axes follow
///   intrinsics.convention:
///   - "opencv": x right, y down, z forward: p_cam = ((u - cx) z / fx, (v - cy) z / fy, z).
///   - "opengl": x right, y up, looking along -z (the pose is an OpenGL camera pose):
///     p_cam = ((u - cx) z / fx, -(v - cy) z / fy, -z). Rows still run top to bottom. This
///     equals the OpenCV point with the pose camera_to_world * diag(1, -1, -1, 1).
///   Pass identity_pose() for camera-frame points (in the camera's own convention).
/// points: [H, W, 3] float32, or float16 bit patterns (uint16) for PointDType::kFloat16.
/// valid: [H, W] uint8, 1 for a valid point. Invalid pixels (z <= 0, NaN or inf, outside
///   [min_depth, max_depth], outside the box) get point (0, 0, 0) and valid 0.
/// Returns the number of valid pixels.
int64_t unproject_depth(const float* depth, const formats::Intrinsics& intrinsics,
                        const Pose& camera_to_world, const UnprojectOptions& options, void* points,
                        uint8_t* valid, PointDType dtype = PointDType::kFloat32);
int64_t unproject_depth(const uint16_t* depth, const formats::Intrinsics& intrinsics,
                        const Pose& camera_to_world, const UnprojectOptions& options, void* points,
                        uint8_t* valid, PointDType dtype = PointDType::kFloat32);

/// For tests and benchmarks: the widest SIMD path unproject_depth may use, 0 (SSE2 and
/// scalar), 1 (AVX2) or 2 (AVX-512F/BW/VL, the default). Paths the CPU lacks are never used;
/// all paths compute the same formula and agree to float rounding (the AVX paths may fuse
/// multiply-adds).
void set_unproject_simd_limit(int level);

/// Nearest-neighbour resizing of `frames` images of [src_h, src_w] pixels of `pixel_bytes`
/// bytes each (any dtype and channel count) into [dst_h, dst_w]. Destination pixel (u, v) takes
/// source pixel (floor((u + 0.5) * src_w / dst_w), floor((v + 0.5) * src_h / dst_h)): every
/// output value is an input value, so no points between foreground and background appear.
void resize_nearest(const void* src, int64_t frames, int src_w, int src_h, size_t pixel_bytes,
                    int dst_w, int dst_h, void* dst);
/// Same on an array shaped {T, H, W, ...}: returns {T, new_h, new_w, ...}.
formats::Array resize_nearest(const formats::Array& frames, int new_w, int new_h);
/// Area-interpolated resize (cv::INTER_AREA) of uint8 RGB frames {T, H, W, 3}.
formats::Array resize_rgb_area(const formats::Array& frames, int new_w, int new_h);

/// Intrinsics of the image resized to new_w x new_h pixels. With sx = new_w / width and
/// sy = new_h / height: fx' = fx sx, fy' = fy sy, cx' = (cx + 0.5) sx - 0.5,
/// cy' = (cy + 0.5) sy - 0.5. The 0.5 terms follow from pixel centres at integer coordinates:
/// the image's left edge is at -0.5 before and after the resize, so a 3-D point projects to
/// the same fraction of the image width and height.
formats::Intrinsics rescale_intrinsics(const formats::Intrinsics& intrinsics, int new_w, int new_h);

// --- The dataset operation behind `pmp preprocess DATASET pointmaps` ------------------------

struct PointmapJobOptions {
  std::vector<std::string> cameras;  ///< empty: every camera with a <depth_prefix>/<cam> stream
  /// "world" (extrinsics), "base" (base_transform * extrinsics) or "camera" (no extrinsics).
  std::string frame = "world";
  std::optional<Pose> base_transform;  ///< world -> base, row-major; required for "base"
  float min_depth = 0.0f;              ///< metres
  float max_depth = std::numeric_limits<float>::infinity();  ///< metres
  std::optional<Box3> box;                                   ///< output frame, metres
  /// If set (width, height): outputs go to a new camera "<cam>_<W>x<H>" with resized depth,
  /// RGB and extrinsics and rescaled intrinsics; the source streams stay as they are.
  std::optional<std::pair<int, int>> size;
  PointDType dtype = PointDType::kFloat32;
  std::string depth_prefix = "depth";  ///< reads <depth_prefix>/<cam>, e.g. "depth_filled"
  std::function<void(size_t, size_t)> progress;  ///< (episodes done, episodes to do)
};

struct PointmapJobReport {
  std::vector<std::string> cameras;  ///< source cameras processed
  std::vector<std::string> streams;  ///< streams written (or already present)
  int64_t episodes_written = 0;      ///< 0 when every episode already had the outputs
  int64_t version_before = 0, version_after = 0;
  int64_t points = 0, valid_points = 0;  ///< pixels unprojected in this run, and valid ones
};

/// Writes pointmap/<cam> and pointmap_valid/<cam> (and with `size` the resized copies) for
/// every episode lacking them, as new committed versions (one per episode, so an interrupted
/// run resumes). Every episode's inputs are checked first (intrinsics present, depth shape
/// equal to the intrinsics' size, extrinsics [4,4] per step), so bad input writes nothing;
/// errors name the dataset, episode, camera and stream.
pmp::Result<PointmapJobReport> compute_pointmaps(const std::filesystem::path& dataset,
                                                 const PointmapJobOptions& options);

}  // namespace pmp::preprocess
