#pragma once
/// ROS 2 message payloads: XCDR1 / CDR as rosbag2 and MCAP store them (a 4-byte
/// encapsulation header, then little- or big-endian plain CDR, each primitive aligned to
/// its size relative to the end of the header). Decoders for the message types of
/// io/bag/bag.h. Every length and every read is checked against the payload: a short or
/// malformed payload is INVALID_ARGUMENT naming the field and the byte offset, never a
/// read out of bounds. Sequence and string lengths are also capped by the bytes left.
/// Thread safety: reentrant free functions.

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "io/bag/bag.h"

namespace vlma::bag {

/// `type` is normalised ("nav_msgs/Odometry"); StampedPose takes Odometry, PoseStamped,
/// PoseWithCovarianceStamped and TransformStamped.
Status DecodeCdr(std::span<const std::uint8_t> payload, Image& out);
Status DecodeCdr(std::span<const std::uint8_t> payload, CompressedImage& out);
Status DecodeCdr(std::span<const std::uint8_t> payload, PointCloud2& out);
Status DecodeCdr(std::span<const std::uint8_t> payload, CameraInfo& out);
Status DecodeCdr(std::span<const std::uint8_t> payload, const std::string& type, StampedPose& out);
Status DecodeCdr(std::span<const std::uint8_t> payload, std::vector<StampedPose>& out);

}  // namespace vlma::bag
