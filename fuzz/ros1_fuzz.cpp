// ROS 1 bag reader (io/bag/ros1_reader.cpp over Debian's rosbag_storage) on arbitrary files:
// open, list topics, read and decode every message of the types vlma reads.
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <string>

#include "io/bag/readers.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vlma::bag;
  static const std::string path = "/tmp/vlma_ros1_fuzz_" + std::to_string(::getpid()) + ".bag";
  if (FILE* f = std::fopen(path.c_str(), "wb")) {
    std::fwrite(data, 1, size, f);
    std::fclose(f);
  }
  auto bag = OpenRos1(path);
  if (!bag.ok()) return 0;
  (void)(*bag)->Topics();
  (void)(*bag)->Read({}, [](const BagMessage& m) {
    Image image;
    PointCloud2 cloud;
    CameraInfo info;
    StampedPose pose;
    std::vector<StampedPose> tf;
    (void)m.Decode(image);
    (void)m.Decode(cloud);
    (void)m.Decode(info);
    (void)m.Decode(pose);
    (void)m.Decode(tf);
    return vlma::Status::Ok();
  });
  return 0;
}
