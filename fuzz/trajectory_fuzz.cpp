// Trajectory readers (io/trajectory.h): TUM (strict and lenient, as uploads are checked),
// KITTI poses (alone, with a times file, with a Tr calibration), EuRoC CSV, and the
// extension dispatch. The first byte picks the reader; for KITTI with times the rest is
// split at the first '|' into poses and times.
#include <cstdint>
#include <string>
#include <vector>

#include "fuzz/fuzz_input.h"
#include "io/trajectory.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vlma;
  if (size == 0) return 0;
  const std::uint8_t* body = data + 1;
  const std::size_t n = size - 1;
  const std::string text(reinterpret_cast<const char*>(body), n);
  switch (data[0] % 8) {
    case 0: (void)ParseTum(text, "fuzz.tum"); break;
    case 1: {
      std::vector<TrajectoryIssue> issues;
      (void)ParseTumLenient(text, &issues);
      break;
    }
    case 2: (void)ReadKitti(fuzz::WriteInput(body, n, "poses.txt")); break;
    case 3: {
      const std::size_t bar = text.find('|');
      const std::string poses = text.substr(0, bar);
      const std::string times = bar == std::string::npos ? std::string() : text.substr(bar + 1);
      const auto* p = reinterpret_cast<const std::uint8_t*>(poses.data());
      const auto* t = reinterpret_cast<const std::uint8_t*>(times.data());
      Pose T_cam0_lidar = Pose::Identity();
      T_cam0_lidar.translation() << 0.1, -0.2, 0.3;
      (void)ReadKitti(fuzz::WriteInput(p, poses.size(), "poses.txt"), fuzz::WriteInput(t, times.size(), "times.txt"),
                      T_cam0_lidar);
      break;
    }
    case 4: (void)ReadEuroc(fuzz::WriteInput(body, n, "in.csv")); break;
    case 5: (void)ReadKittiVeloToCam(fuzz::WriteInput(body, n, "calib.txt")); break;
    case 6: (void)ReadTrajectory(fuzz::WriteInput(body, n, "in.txt")); break;
    default: (void)ReadTrajectory(fuzz::WriteInput(body, n, "in.tum")); break;
  }
  return 0;
}
