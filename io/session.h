#pragma once
/// A mapping session on disk and its validating loader.
///
/// Layout of a session directory:
///   trajectory.tum          estimated T_world_lidar in the session's own world frame (TUM)
///   calibration.yaml        camera + T_lidar_camera (see io/calibration.h); optional when
///                           the session has no images (lidar-only)
///   metadata.yaml           optional: asset, capture_date, camera, lidar, anything else
///   images/<t_ns>.png|.jpg  camera images, file name = timestamp in integer nanoseconds
///   scans/<t_ns>.pcd|.ply|.bin   lidar scans in the lidar frame at that timestamp
///   ground_truth.tum        optional (simulator): true T_asset_lidar
/// Images and scans are loaded lazily (a 2000-scan session never sits in memory).

#include <filesystem>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/status.h"
#include "core/types.h"
#include "io/calibration.h"
#include "io/image.h"
#include "io/pointcloud.h"
#include "io/trajectory.h"

namespace vlma {

struct SessionMetadata {
  std::string asset;
  std::string capture_date;  ///< ISO 8601 date, e.g. 2026-05-01
  std::string camera;        ///< sensor names
  std::string lidar;
  std::map<std::string, std::string> extra;  ///< any other top-level scalar keys
};
Result<SessionMetadata> ReadMetadata(const std::filesystem::path& path);
Status WriteMetadata(const std::filesystem::path& path, const SessionMetadata& metadata);

struct StampedFile {
  TimeNs stamp = 0;
  std::filesystem::path path;
};

/// One problem found by the loader. `file` is relative to the session root.
struct SessionIssue {
  enum class Severity { kWarning, kError };
  Severity severity = Severity::kError;
  std::string file;
  int line = 0;        ///< 0 when not line-based
  std::string field;   ///< e.g. "qw", "image_width"; empty when not applicable
  std::string message;
  std::string ToString() const;  ///< "error: trajectory.tum:12: field qw: ..."
};

struct SessionReport {
  std::vector<SessionIssue> issues;
  size_t errors() const;
  size_t warnings() const;
  bool ok() const { return errors() == 0; }
  std::string ToString() const;  ///< one issue per line
};

struct SessionLoadOptions {
  bool require_images = false;     ///< error if there are no images
  bool check_image_headers = true; ///< read each image's header to compare with calibration
  /// Decode every image fully (VerifyImage: truncated or undecodable files are errors).
  /// Slower (every image is decoded once); vlma-server turns it on for uploads.
  bool verify_images = false;
  std::int64_t max_image_pixels = 50'000'000;  ///< larger images are errors (with either check)
  bool check_scans = true;         ///< open every scan (catches empty/unreadable files; slower)
  /// Images/scans may lie this far outside the trajectory span before it is an error;
  /// inside the tolerance they are kept and reported as warnings. Seconds.
  double time_tolerance_s = 0.0;
};

struct Session {
  std::filesystem::path root;
  std::optional<Calibration> calibration;
  Trajectory trajectory;
  std::optional<Trajectory> ground_truth;
  SessionMetadata metadata;
  std::vector<StampedFile> images;  ///< sorted by stamp
  std::vector<StampedFile> scans;   ///< sorted by stamp
  /// Optional: where scans come from when not from files (e.g. an archive). When set,
  /// LoadScan(i) returns scan_source(i) and scans[i].path may be empty. Must be
  /// thread-safe (scans are loaded concurrently).
  std::function<Result<PointCloud>(size_t)> scan_source;

  Result<Image> LoadImage(size_t i, bool grayscale = true) const;
  Result<PointCloud> LoadScan(size_t i) const;
};

/// Loads and validates a session directory. Every problem is listed in `report` (if given)
/// with file and line/field; the call fails (INVALID_ARGUMENT / NOT_FOUND, message = the
/// first errors) if any error was found. Files outside the trajectory span are errors
/// (beyond the tolerance) and are not listed in the Session.
Result<Session> LoadSession(const std::filesystem::path& root, const SessionLoadOptions& options = {},
                            SessionReport* report = nullptr);

/// Parses "<digits>.<ext>" into a nanosecond timestamp; nullopt otherwise.
std::optional<TimeNs> StampFromFileName(const std::filesystem::path& file);

}  // namespace vlma
