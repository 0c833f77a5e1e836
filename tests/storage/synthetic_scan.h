#pragma once
// A realistic spinning-lidar scan without the simulator: 16 rings (-15..+15 deg, 2 deg
// apart) x 1500 azimuth steps = 24 000 points in firing order (azimuth-major, like a
// VLP-16 packet stream), ray-cast against a tunnel-like box (ground 1.8 m below the
// sensor, ceiling 6 m above, side walls at +-8 m with 0.3 m relief, end walls at +-50 m),
// so ranges span ~7-51 m, with 1 cm range noise and integer 0..255 intensities.

#include <algorithm>
#include <cmath>
#include <random>

#include "io/pointcloud.h"

namespace vlma::storage_test {

inline PointCloud SyntheticLidarScan(unsigned seed, int rings = 16, int steps = 1500) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, 0.01);
  std::uniform_int_distribution<int> speckle(-6, 6);
  PointCloud cloud;
  cloud.points.reserve(static_cast<size_t>(rings * steps));
  cloud.intensity.reserve(static_cast<size_t>(rings * steps));
  for (int a = 0; a < steps; ++a) {
    const double azimuth = 2.0 * M_PI * a / steps;
    for (int r = 0; r < rings; ++r) {
      const double elevation = (-15.0 + 30.0 * r / std::max(1, rings - 1)) * M_PI / 180.0;
      const double dx = std::cos(elevation) * std::cos(azimuth), dy = std::cos(elevation) * std::sin(azimuth);
      const double dz = std::sin(elevation);
      double t = 60.0;
      int surface = 0;
      auto hit = [&](double candidate, int id) {
        if (candidate > 0.0 && candidate < t) {
          t = candidate;
          surface = id;
        }
      };
      if (dz < 0) hit(-1.8 / dz, 1);
      if (dz > 0) hit(6.0 / dz, 2);
      if (std::abs(dy) > 1e-9) {
        const double x_guess = dx * (8.0 / std::abs(dy));
        hit((8.0 + 0.3 * std::sin(0.7 * x_guess)) / std::abs(dy), 3);
      }
      if (std::abs(dx) > 1e-9) hit(50.0 / std::abs(dx), 4);
      t = std::clamp(t + noise(rng), 1.0, 60.0);
      cloud.points.emplace_back(static_cast<float>(t * dx), static_cast<float>(t * dy), static_cast<float>(t * dz));
      const int base = surface == 1 ? 40 : surface == 3 ? 90 : 140;
      cloud.intensity.push_back(static_cast<float>(std::clamp(base + speckle(rng) - static_cast<int>(t), 0, 255)));
    }
  }
  return cloud;
}

}  // namespace vlma::storage_test
