#pragma once
/// Lidar depth at matched image features: the translation of a registration's initial guess.
///
/// A verified image pair gives the rotation between the two cameras and its inlier matches,
/// but the essential matrix leaves the scale of the translation unknown (and, at a small
/// baseline, its direction too). With a lidar cloud around each image, an inlier whose ray
/// hits the lidar in both images is one 3-D point seen from both sensors; with the rotation
/// fixed, each such pair votes t = p_A - R_A_B p_B, and the component-wise median of the
/// votes, kept only when enough votes agree with it, is the translation. The votes are
/// robust to foreground/background mix-ups at depth edges and to a minority of wrong
/// matches; a repetitive structure that fools the matcher consistently is left to GICP.
///
/// Frames: cloud_a is in frame A (a lidar frame: the reference aggregate's middle scan),
/// T_A_camera_a places camera a at its image time in A; likewise B, b. Camera frames as in
/// core/camera.h. Coordinates of features are normalised undistorted (x/z, y/z), as
/// CameraIntrinsics::PixelToNormalized gives. Pure functions, thread-safe.

#include <cstddef>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "core/status.h"
#include "core/types.h"
#include "io/pointcloud.h"

namespace vlma {

struct DepthGuessOptions {
  /// A lidar point gives a feature its depth when its projection lies within this angle of
  /// the feature's ray, expressed in pixels of the given focal length; (0, 50].
  double max_ray_distance_px = 5.0;
  double min_depth = 0.5;   ///< m along the optical axis; nearer points are ignored, > 0
  double max_depth = 60.0;  ///< m; farther points are ignored, > min_depth
  double vote_inlier_m = 0.5;  ///< m: votes this close to the median agree with it, > 0
  size_t min_votes = 5;        ///< features with depth in both images needed, >= 1
  double min_agreement = 0.5;  ///< agreeing votes / votes needed, in (0, 1]

  Status Validate() const;  ///< INVALID_ARGUMENT naming the field
};

/// Depth (m, along the optical axis) of each feature's ray: of the cloud point nearest to the ray
/// among those that project within `radius` (normalised units, i.e. radians near the axis),
/// except that a point more than 20 % nearer than the current choice replaces it (the
/// nearest surface wins at occlusion edges); NaN where none. T_cloud_camera places the camera
/// in the cloud's frame. O(points + features).
std::vector<float> DepthAtFeatures(const PointCloud& cloud, const Pose& T_cloud_camera,
                                   std::span<const Eigen::Vector2d> normalized, double radius,
                                   double min_depth, double max_depth);

struct DepthGuess {
  bool ok = false;            ///< enough votes agreed; otherwise T_A_B keeps a zero translation
  size_t depth_a = 0;         ///< features with lidar depth in image a
  size_t depth_b = 0;         ///< ... in image b
  size_t votes = 0;           ///< features with depth in both
  size_t agreeing = 0;        ///< votes within vote_inlier_m of the median
  double spread_m = 0;        ///< median distance of the votes from the median vote, m
  Pose T_A_B = Pose::Identity();  ///< rotation R_A_B as given, translation from the votes
};

/// R_A_B: the rotation between the lidar frames (its translation is ignored). normalized_a
/// [k] and normalized_b[k] are the k-th inlier match. focal_px converts
/// max_ray_distance_px into a normalised radius. INVALID_ARGUMENT for bad options, a
/// focal length <= 0, or feature lists of different lengths.
Result<DepthGuess> GuessTranslationFromDepth(const Pose& R_A_B, const PointCloud& cloud_a, const Pose& T_A_camera_a,
                                             std::span<const Eigen::Vector2d> normalized_a,
                                             const PointCloud& cloud_b, const Pose& T_B_camera_b,
                                             std::span<const Eigen::Vector2d> normalized_b, double focal_px,
                                             const DepthGuessOptions& options = {});

}  // namespace vlma
