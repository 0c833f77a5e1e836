#pragma once
/// Which camera view shows a change best (for its before/after images): among candidate
/// camera poses, the one that sees the point in front of it, inside the image (with a
/// margin), nearest, and nearest the image centre. Frames: T_frame_camera maps camera-frame
/// points (x right, y down, z forward) into the frame of `point`. Pure; thread-safe.

#include <optional>
#include <span>

#include <Eigen/Core>

#include "core/camera.h"
#include "core/types.h"

namespace vlma::changes {

struct View {
  size_t index = 0;          ///< into the candidate poses
  Eigen::Vector2d pixel;     ///< where the point projects, pixels
  double distance_m = 0.0;   ///< camera centre to the point
};

/// Score = distance * (1 + off-centre fraction); views farther than max_distance_m or with
/// the point outside the image (margin: `margin` of the image size) are not candidates.
std::optional<View> BestView(const Eigen::Vector3d& point, std::span<const Pose> T_frame_camera,
                             const CameraIntrinsics& camera, double max_distance_m = 20.0, double margin = 0.05);

}  // namespace vlma::changes
