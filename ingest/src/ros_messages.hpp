// The ROS 2 message types pmp maps to dataset streams, read from decoded CDR values
// (ros2msg.hpp): sensor_msgs Image / CompressedImage (and image_transport's compressedDepth),
// CameraInfo, JointState, geometry_msgs PoseStamped / TransformStamped, tf2_msgs/TFMessage,
// std_msgs/String. Fields are looked up by name, so any type with the same fields reads too.
// Private to pmp_ingest. Every error starts with `origin` (bag, topic, message index).
#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "pmp/core/status.hpp"
#include "pmp/ingest/cameras.hpp"
#include "ros2msg.hpp"

namespace pmp::ingest::rosmsg {

/// header.stamp in nanoseconds, or -1 if the message has no header.
int64_t stamp_ns(const ros2::Value& msg);
/// header.frame_id, or "".
std::string frame_id(const ros2::Value& msg);

/// True for sensor_msgs/CompressedImage-like messages (a `format` and `data`, no `encoding`).
bool is_compressed(const ros2::Value& msg);

/// Width and height of an Image (from its fields) or a CompressedImage (its header bytes
/// decoded), pixels.
pmp::Result<cv::Size> image_size(const ros2::Value& msg, const std::string& origin);

/// A colour image as RGB uint8, CV_8UC3 [height, width]: Image rgb8, bgr8, rgba8, bgra8, mono8
/// (grey to RGB), or a CompressedImage (JPEG or PNG).
pmp::Result<cv::Mat> colour_image(const ros2::Value& msg, const std::string& origin);

/// A depth image as float32 metres, CV_32FC1 [height, width], 0 where there is no measurement:
/// Image 16UC1 / mono16 (times `depth_scale` metres per unit) or 32FC1 (metres; NaN and inf
/// become 0), a CompressedImage PNG of 16-bit units, or image_transport's compressedDepth
/// (a 12-byte header, then PNG: 16UC1 units, or 32FC1 quantised inverse depth).
pmp::Result<cv::Mat> depth_image(const ros2::Value& msg, double depth_scale,
                                 const std::string& origin);

/// CameraInfo as camera parameters: width, height, K (fx, fy, cx, cy) and the distortion
/// (plumb_bob / rational_polynomial coefficients; equidistant is refused).
pmp::Result<CameraParams> camera_info(const ros2::Value& msg, const std::string& origin);

/// geometry_msgs/Pose (position, orientation) or Transform (translation, rotation) -> Pose.
pmp::Result<Pose> pose_of(const ros2::Value& pose_or_transform, const std::string& origin);

/// A JointState's `field` ("position", "velocity", "effort") for `joints`, by name. Errors
/// name a missing joint.
pmp::Result<std::vector<double>> joint_values(const ros2::Value& msg,
                                              const std::vector<std::string>& joints,
                                              const std::string& field, const std::string& origin);
/// The numbers at a dotted field path of any message: "wrench.force.x" (one), "position" (every
/// element of a numeric array), "position[2]" (one element), "wrench.force" (a struct's numbers
/// in field order, strings left out). Errors name the path.
pmp::Result<std::vector<double>> numbers_at(const ros2::Value& msg, const std::string& path,
                                            const std::string& origin);

/// The names of a JointState.
std::vector<std::string> joint_names(const ros2::Value& msg);

}  // namespace pmp::ingest::rosmsg
