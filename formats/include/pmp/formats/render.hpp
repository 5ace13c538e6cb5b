// Pictures of what a dataset holds, for people: one PNG per step with every camera.
#pragma once

#include <filesystem>

#include "pmp/formats/dataset.hpp"

namespace pmp::formats {

/// Renders step `frame` of episode `episode`: one column per camera, rows RGB, depth as a
/// colour map (with its range printed), point-map XYZ shown as RGB (each axis scaled over the
/// valid points). Streams a camera lacks are left blank with a label. Writes a PNG.
Status render_step_png(const Dataset& dataset, int64_t episode, int64_t frame,
                       const std::filesystem::path& out);

}  // namespace pmp::formats
