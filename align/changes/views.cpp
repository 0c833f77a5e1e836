#include "align/changes/views.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace vlma::changes {

std::optional<View> BestView(const Eigen::Vector3d& point, std::span<const Pose> T_frame_camera, const CameraIntrinsics& camera,
                             double max_distance_m, double margin) {
  std::optional<View> best;
  double best_score = std::numeric_limits<double>::infinity();
  const double w = camera.width, h = camera.height;
  for (size_t i = 0; i < T_frame_camera.size(); ++i) {
    const Eigen::Vector3d pc = T_frame_camera[i].inverse() * point;
    if (pc.z() < 0.3) continue;
    const double d = pc.norm();
    if (d > max_distance_m) continue;
    const auto px = camera.Project(pc);
    if (!px) continue;
    if (px->x() < margin * w || px->x() > (1 - margin) * w || px->y() < margin * h || px->y() > (1 - margin) * h) continue;
    const double off = std::hypot(px->x() / w - 0.5, px->y() / h - 0.5) / std::sqrt(0.5);
    const double score = d * (1.0 + off);
    if (score < best_score) {
      best_score = score;
      best = View{i, *px, d};
    }
  }
  return best;
}

}  // namespace vlma::changes
