// What the two HDF5 sources (robomimic.cpp, aloha.cpp) share beyond hdf5_io: stream
// declarations, reading a numeric dataset as float32 with its checks, flips, timestamps,
// camera-file checks.
#pragma once

#include <cstdint>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "hdf5_io.hpp"
#include "pmp/formats/types.hpp"
#include "pmp/ingest/cameras.hpp"

namespace pmp::ingest {

/// A stream declaration with pmp's usual codec for its kind: PNG for rgb/, zstd+shuffle for
/// float data, zstd+delta for the timestamp, zstd otherwise.
formats::StreamSpec make_stream_spec(const std::string& name, formats::DType dtype,
                                     std::vector<int64_t> shape, nlohmann::json attrs = {});

/// The pmp dtype that holds a dataset's elements losslessly (bool as uint8); nullopt for
/// types pmp has no match for (uint32, uint64, int8, strings).
std::optional<formats::DType> dtype_for(const h5::DatasetInfo& info);

/// Reads a float dataset of shape [rows, per_step...] (float32 or float64; integers are
/// refused, since a command stored as integers is a sign of a wrong file) as float32.
/// `per_step` may hold -1 for "any".
pmp::Result<std::vector<float>> read_float_rows(const h5::File& file, const std::string& path,
                                                int64_t rows, const std::vector<int64_t>& per_step,
                                                const std::string& what);

/// Flips `frames` images of `height` rows of `row_bytes` bytes each upside down, in place.
void flip_rows(uint8_t* data, int64_t frames, int64_t height, size_t row_bytes);

/// Step t's time in nanoseconds at a fixed rate: round(t * 1e9 / rate_hz).
std::vector<int64_t> fixed_rate_timestamps(int64_t steps, double rate_hz);

/// Fails if the camera file names a camera the input does not have (a misspelt name would
/// otherwise silently lose its parameters). `origin` names the input in the message.
pmp::Status check_camera_names(const CameraFile& cameras, const std::set<std::string>& known,
                               const std::string& origin);

/// Returns the static camera-to-world pose of a camera file entry as 16 floats (OpenCV axes).
std::vector<float> pose_floats(const Pose& pose);

}  // namespace pmp::ingest
