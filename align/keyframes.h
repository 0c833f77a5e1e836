#pragma once
/// Keyframe selection (paper, VPR section): which images of a session go into the image
/// database, and which scans a lidar-only session uses as its keyframes.
///
/// Rule: the first candidate is a keyframe; afterwards a candidate becomes a keyframe when
/// the sensor moved more than `min_distance` metres OR rotated more than `min_angle_deg`
/// degrees since the LAST KEYFRAME (not since the previous candidate), measured on the
/// session's estimated trajectory (T_world_lidar, interpolated at the candidate's stamp).
/// For images the pose is the camera's: T_world_camera = T_world_lidar(t) * T_lidar_camera
/// (identity extrinsic when the session has no calibration).
///
/// Pure functions of their inputs (they never load an image or a scan); thread-safe.

#include <cstddef>
#include <vector>

#include "core/status.h"
#include "core/types.h"
#include "io/session.h"

namespace vlma {

struct KeyframeOptions {
  /// Images are considered at most at this rate, Hz (paper: 5). +infinity = every image.
  double max_image_rate_hz = 5.0;
  /// A new keyframe when the sensor moved more than this since the last keyframe, metres.
  double min_distance = 2.0;
  /// ... or rotated more than this since the last keyframe, degrees, in [0, 180].
  double min_angle_deg = 45.0;

  /// INVALID_ARGUMENT naming the field: max_image_rate_hz must be > 0 (infinity allowed),
  /// min_distance finite and >= 0, min_angle_deg finite and in [0, 180].
  Status Validate() const;
};

/// Indices into session.images (increasing) of the images whose stamps lie inside the
/// trajectory span [begin_time, end_time], thinned to at most `max_rate_hz`:
/// a greedy pass keeps an image when it is at least 0.9 / max_rate_hz after the nominal
/// slot of the previous kept one; slots advance by at least 1 / max_rate_hz and stay within
/// 0.1 / max_rate_hz of the kept image's stamp, so
///   - a 10 Hz stream (clock jitter below 10 % of the 5 Hz period) keeps every 2nd image,
///   - over any time window of w seconds at most floor(w * max_rate_hz + 1.2) images are
///     kept (the long-run rate never exceeds max_rate_hz), and
///   - consecutive kept images are at least 0.8 / max_rate_hz apart.
/// +infinity keeps every image in the span. Empty for an empty trajectory or a rate that is
/// not > 0 (including NaN).
std::vector<size_t> SelectImagesByRate(const Session& session, double max_rate_hz);

/// Image keyframes: SelectImagesByRate(session, options.max_image_rate_hz), then the motion
/// rule above on the camera poses. Indices into session.images, increasing.
/// Precondition: options.Validate() is ok; otherwise nothing is selected (empty result).
std::vector<size_t> SelectKeyframes(const Session& session, const KeyframeOptions& options);

/// Lidar-only keyframes (for LMA on sessions without images): the motion rule on the lidar
/// poses at the scan stamps; scans outside the trajectory span are never selected.
/// options.max_image_rate_hz is not used. Indices into session.scans, increasing.
/// Precondition as for SelectKeyframes.
std::vector<size_t> SelectScanKeyframes(const Session& session, const KeyframeOptions& options);

/// The motion rule on a sequence of poses (any one frame): indices into `poses` of the
/// keyframes; the first pose is always one (empty input gives an empty result).
/// Strictly greater than the thresholds: moving exactly min_distance does not trigger.
std::vector<size_t> SelectByMotion(const std::vector<Pose>& poses, double min_distance,
                                   double min_angle_deg);

}  // namespace vlma
