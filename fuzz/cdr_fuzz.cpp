// CDR decoders (io/bag/cdr.h), as the MCAP and rosbag2 SQLite (.db3) readers feed them: the
// first byte picks the message type, the rest is the payload.
#include <cstdint>
#include <span>

#include "io/bag/cdr.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vlma::bag;
  if (size == 0) return 0;
  const std::span<const std::uint8_t> payload(data + 1, size - 1);
  static const char* const kPoseTypes[] = {"nav_msgs/Odometry", "geometry_msgs/PoseStamped",
                                           "geometry_msgs/PoseWithCovarianceStamped", "geometry_msgs/TransformStamped"};
  switch (data[0] % 8) {
    case 0: { Image m; (void)DecodeCdr(payload, m); break; }
    case 1: { CompressedImage m; (void)DecodeCdr(payload, m); break; }
    case 2: { PointCloud2 m; (void)DecodeCdr(payload, m); break; }
    case 3: { CameraInfo m; (void)DecodeCdr(payload, m); break; }
    case 4: { std::vector<StampedPose> m; (void)DecodeCdr(payload, m); break; }
    default: { StampedPose m; (void)DecodeCdr(payload, kPoseTypes[data[0] % 4], m); break; }
  }
  return 0;
}
