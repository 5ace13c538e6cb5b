// The pictures and point clouds of one step, as the page asks for them: decoded from the
// dataset's streams and encoded for the browser (PNG, or raw little-endian arrays).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "pmp/core/geometry.hpp"
#include "reply.hpp"

namespace pmp::formats {
class Dataset;
struct EpisodeInfo;
}  // namespace pmp::formats

namespace pmp::view {

/// Image kinds of one camera.
enum class ImageKind { kRgb, kDepth, kPointmap, kValid };
/// "rgb", "depth", "pointmap", "valid"; nullopt for anything else.
std::optional<ImageKind> image_kind_from_name(const std::string& name);

/// One camera's point map at one step: stored (pointmap/<cam>) or, lacking that, unprojected
/// from depth/<cam> with the episode's intrinsics and extrinsics/<cam> (identity without).
struct PointMap {
  int width = 0, height = 0;   ///< pixels
  std::vector<float> xyz;      ///< [H, W, 3] metres, world frame (invalid: 0)
  std::vector<uint8_t> valid;  ///< [H, W], 1 where measured
  bool computed = false;       ///< true when unprojected here, not read from a stream
  int64_t valid_count = 0;
};
/// nullopt when the camera has neither a point map nor depth with intrinsics. Throws
/// std::runtime_error with the dataset's message when a block cannot be read.
std::optional<PointMap> read_point_map(const formats::Dataset& dataset,
                                       const formats::EpisodeInfo& episode,
                                       const std::string& camera, int64_t step);

/// The camera-to-world pose at `step` (extrinsics/<cam>), or nullopt without the stream.
std::optional<Pose> read_extrinsics(const formats::Dataset& dataset,
                                    const formats::EpisodeInfo& episode, const std::string& camera,
                                    int64_t step);

/// A PNG of one camera image at `step`:
///   rgb       the RGB image as stored (JPEG with `jpeg`);
///   depth     the turbo colour map over the frame's valid range (headers X-Pmp-Min and
///             X-Pmp-Max: metres);
///   pointmap  x, y, z as red, green, blue, each scaled over the valid points (headers
///             X-Pmp-Range: "xmin,xmax,ymin,ymax,zmin,zmax" metres, X-Pmp-Valid: count,
///             X-Pmp-Computed: 1 when unprojected from depth);
///   valid     white where the point map (or, without one, the depth) is valid.
/// 404 when the camera lacks the streams for `kind`.
Reply camera_image(const formats::Dataset& dataset, const formats::EpisodeInfo& episode,
                   const std::string& camera, ImageKind kind, int64_t step, bool jpeg);

/// The turbo colour map as a 256 x 1 PNG: the page's depth legend.
Reply depth_colormap_png();

/// The fused point cloud of a step: every listed camera's valid points in the world frame,
/// coloured by its RGB image when it has one of the same size (grey otherwise), thinned by a
/// regular pixel stride to at most `max_points`. Body: float32 xyz [N, 3] then uint8 rgb
/// [N, 3], little-endian. Headers X-Pmp-Points (N) and X-Pmp-Cameras
/// ("name:count,name:count", in body order).
Reply fused_cloud(const formats::Dataset& dataset, const formats::EpisodeInfo& episode,
                  const std::vector<std::string>& cameras, int64_t step, int64_t max_points);

/// The `pmp preprocess pointcloud` cloud (kind "pointcloud": its colour when [N,6], else
/// height-coloured) or the PointPatch patches (kind "patches": centre + offsets, one colour
/// per patch) of a step, in the fused cloud's body layout. 404 when the streams are absent.
Reply sampled_cloud(const formats::Dataset& dataset, const formats::EpisodeInfo& episode,
                    const std::string& kind, int64_t step);

}  // namespace pmp::view
