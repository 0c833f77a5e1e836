#include "io/session.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <set>
#include <string_view>

#include "io/yaml.h"
#include "io/text.h"

namespace vlma {
namespace fs = std::filesystem;

namespace {

using io_internal::FormatSeconds;
using io_internal::IsSpace;
using io_internal::SplitWhitespace;
using io_internal::Trim;

constexpr const char* kTrajectoryFile = "trajectory.tum";
constexpr const char* kCalibrationFile = "calibration.yaml";
constexpr const char* kMetadataFile = "metadata.yaml";
constexpr const char* kGroundTruthFile = "ground_truth.tum";
constexpr size_t kMessageErrors = 3;  // errors quoted in the failing Status

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

bool IsIsoDate(const std::string& s) {
  if (s.size() != 10 || s[4] != '-' || s[7] != '-') return false;
  for (size_t i : {0, 1, 2, 3, 5, 6, 8, 9}) {
    if (!std::isdigit(static_cast<unsigned char>(s[i]))) return false;
  }
  const int month = std::stoi(s.substr(5, 2)), day = std::stoi(s.substr(8, 2));
  return month >= 1 && month <= 12 && day >= 1 && day <= 31;
}

/// Collects issues and knows the session root.
class Checker {
 public:
  Checker(fs::path root, const SessionLoadOptions& options) : root_(std::move(root)), options_(options) {
    std::error_code ec;
    canonical_root_ = fs::weakly_canonical(root_, ec);
    if (ec) canonical_root_ = fs::absolute(root_, ec);
  }

  void Error(const std::string& file, int line, const std::string& field, const std::string& message) {
    issues.push_back({SessionIssue::Severity::kError, file, line, field, message});
  }
  void Warning(const std::string& file, const std::string& message) {
    issues.push_back({SessionIssue::Severity::kWarning, file, 0, "", message});
  }

  /// Turns a reader's Status ("<path>:<line>: field '<f>': <text>") into an issue.
  void ErrorFromStatus(const std::string& file, const fs::path& path, const Status& status) {
    std::string_view m = status.message();
    int line = 0;
    std::string field;
    const std::string source = path.string();
    if (m.substr(0, source.size()) == source) {
      m.remove_prefix(source.size());
      if (m.size() > 1 && m[0] == ':' && std::isdigit(static_cast<unsigned char>(m[1]))) {
        const auto [ptr, ec] = std::from_chars(m.data() + 1, m.data() + m.size(), line);
        if (ec != std::errc()) line = 0;
        m.remove_prefix(static_cast<size_t>(ptr - m.data()));
      }
      if (m.substr(0, 2) == ": ") m.remove_prefix(2);
      if (m.substr(0, 7) == "field '") {
        const size_t end = m.find("': ", 7);
        if (end != std::string_view::npos) {
          field = std::string(m.substr(7, end - 7));
          m.remove_prefix(end + 3);
        }
      }
    }
    Error(file, line, field, std::string(m));
  }

  /// True if `path` may be used; a symlink resolving outside the session is reported.
  bool InsideSession(const fs::path& path, const std::string& file) {
    std::error_code ec;
    if (!fs::is_symlink(fs::symlink_status(path, ec))) return true;
    const fs::path target = fs::weakly_canonical(path, ec);
    if (ec) {
      Error(file, 0, "", "cannot resolve symlink: " + ec.message());
      return false;
    }
    const auto [r, t] = std::mismatch(canonical_root_.begin(), canonical_root_.end(), target.begin(), target.end());
    if (r != canonical_root_.end()) {
      Error(file, 0, "", "symlink points outside the session directory (to '" + target.string() + "'); skipped");
      return false;
    }
    return true;
  }

  /// The file `name` in the root if it exists and may be used.
  std::optional<fs::path> TopLevelFile(const std::string& name) {
    const fs::path path = root_ / name;
    std::error_code ec;
    if (!fs::exists(fs::symlink_status(path, ec))) return std::nullopt;
    if (!InsideSession(path, name)) return std::nullopt;
    if (!fs::is_regular_file(path, ec)) {
      Error(name, 0, "", "not a regular file");
      return std::nullopt;
    }
    return path;
  }

  std::optional<std::string> ReadText(const fs::path& path, const std::string& file) {
    std::ifstream in(path, std::ios::binary);
    if (!in) {
      Error(file, 0, "", "cannot open the file");
      return std::nullopt;
    }
    std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (in.bad()) {
      Error(file, 0, "", "error while reading the file");
      return std::nullopt;
    }
    return text;
  }

  std::optional<Trajectory> LoadTrajectoryFile(const std::string& name) {
    const auto path = TopLevelFile(name);
    if (!path) return std::nullopt;
    const auto text = ReadText(*path, name);
    if (!text) return std::nullopt;
    std::vector<TrajectoryIssue> problems;
    Trajectory trajectory = ParseTumLenient(*text, &problems);
    for (const auto& p : problems) Error(name, p.line, p.field, p.message);
    if (trajectory.empty()) {
      Error(name, 0, "", text->empty() ? "empty file" : "no valid poses");
      return std::nullopt;
    }
    return trajectory;
  }

  /// Lists `<dir>/<t_ns>.<ext>` files, reporting every entry that cannot be used.
  std::vector<StampedFile> ListStampedFiles(const std::string& dir, const std::set<std::string>& extensions) {
    std::vector<StampedFile> files;
    const fs::path path = root_ / dir;
    std::error_code ec;
    if (!fs::exists(fs::symlink_status(path, ec)) || !InsideSession(path, dir + "/")) return files;
    if (!fs::is_directory(path, ec)) {
      Error(dir, 0, "", "expected a directory");
      return files;
    }
    std::vector<fs::path> entries;
    for (fs::directory_iterator it(path, ec), end; !ec && it != end; it.increment(ec)) entries.push_back(it->path());
    if (ec) Error(dir + "/", 0, "", "cannot list the directory: " + ec.message());
    std::sort(entries.begin(), entries.end());

    std::map<TimeNs, std::string> seen;
    std::string allowed;
    for (const auto& e : extensions) allowed += (allowed.empty() ? "" : ", ") + e;
    for (const fs::path& entry : entries) {
      const std::string file = dir + "/" + entry.filename().string();
      if (!InsideSession(entry, file)) continue;
      if (fs::is_directory(entry, ec)) {
        Warning(file, "subdirectory ignored");
        continue;
      }
      if (!fs::is_regular_file(entry, ec)) {
        Error(file, 0, "", "not a regular file (dangling symlink?)");
        continue;
      }
      const auto stamp = StampFromFileName(entry);
      if (!stamp) {
        Error(file, 0, "", "file name is not '<integer nanoseconds>.<ext>'");
        continue;
      }
      const std::string ext = Lower(entry.extension().string());
      if (extensions.count(ext) == 0) {
        Error(file, 0, "", "unsupported extension '" + ext + "' (expected " + allowed + ")");
        continue;
      }
      if (fs::file_size(entry, ec) == 0 || ec) {
        Error(file, 0, "", ec ? "cannot read the file size" : "empty file");
        continue;
      }
      if (const auto [it, inserted] = seen.emplace(*stamp, file); !inserted) {
        Error(file, 0, "", "duplicate timestamp " + std::to_string(*stamp) + " ns (also " + it->second + ")");
        continue;
      }
      files.push_back({*stamp, entry});
    }
    std::sort(files.begin(), files.end(), [](const StampedFile& a, const StampedFile& b) { return a.stamp < b.stamp; });
    return files;
  }

  /// Drops files outside the trajectory span beyond the tolerance (errors); files within
  /// the tolerance stay, with a warning.
  void CheckSpan(std::vector<StampedFile>& files, const std::string& dir, const Trajectory& trajectory) {
    if (trajectory.empty()) return;
    const TimeNs tolerance = FromSeconds(std::max(0.0, options_.time_tolerance_s));
    const std::string span = "[" + FormatSeconds(trajectory.begin_time()) + ", " +
                             FormatSeconds(trajectory.end_time()) + "] s";
    std::erase_if(files, [&](const StampedFile& f) {
      const TimeNs outside = f.stamp < trajectory.begin_time() ? trajectory.begin_time() - f.stamp
                             : f.stamp > trajectory.end_time() ? f.stamp - trajectory.end_time()
                                                               : 0;
      if (outside == 0) return false;
      const std::string file = dir + "/" + f.path.filename().string();
      const std::string what = "timestamp " + FormatSeconds(f.stamp) + " s lies " + FormatSeconds(outside) +
                               " s outside the trajectory span " + span;
      if (outside > tolerance) {
        Error(file, 0, "", what + " (tolerance " + FormatSeconds(tolerance) + " s); excluded");
        return true;
      }
      Warning(file, what + " (within the tolerance)");
      return false;
    });
  }

  std::vector<SessionIssue> issues;

 private:
  fs::path root_;
  fs::path canonical_root_;
  const SessionLoadOptions& options_;
};

}  // namespace

// ---------------------------------------------------------------- metadata

Result<SessionMetadata> ReadMetadata(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(const YamlNode root, ReadYamlFile(path.string()));
  SessionMetadata metadata;
  if (root.kind == YamlNode::Kind::kNull) return metadata;
  if (!root.IsMap()) return InvalidArgument(path.string() + ": expected a YAML mapping at the top level");
  const std::pair<const char*, std::string*> known[] = {{"asset", &metadata.asset},
                                                        {"capture_date", &metadata.capture_date},
                                                        {"camera", &metadata.camera},
                                                        {"lidar", &metadata.lidar}};
  for (const auto& entry : root.map) {
    const std::string& key = entry.first;
    const YamlNode& node = entry.second;
    const std::string at = path.string() + ":" + std::to_string(node.line) + ": field '" + key + "': ";
    const auto k = std::find_if(std::begin(known), std::end(known), [&](const auto& p) { return key == p.first; });
    if (k != std::end(known)) {
      if (node.kind == YamlNode::Kind::kNull) continue;
      if (!node.IsScalar()) return InvalidArgument(at + "expected a string");
      *k->second = node.scalar;
    } else if (node.IsScalar()) {
      metadata.extra[key] = node.scalar;
    }
  }
  if (!metadata.capture_date.empty() && !IsIsoDate(metadata.capture_date)) {
    const YamlNode* node = root.Find("capture_date");
    return InvalidArgument(path.string() + ":" + std::to_string(node->line) + ": field 'capture_date': '" +
                           metadata.capture_date + "' is not an ISO 8601 date (YYYY-MM-DD)");
  }
  return metadata;
}

Status WriteMetadata(const std::filesystem::path& path, const SessionMetadata& metadata) {
  if (!metadata.capture_date.empty() && !IsIsoDate(metadata.capture_date)) {
    return InvalidArgument("cannot write '" + path.string() + "': capture_date '" + metadata.capture_date +
                           "' is not an ISO 8601 date (YYYY-MM-DD)");
  }
  YAML::Emitter out;
  out << YAML::BeginMap;
  const std::pair<const char*, const std::string*> known[] = {{"asset", &metadata.asset},
                                                              {"capture_date", &metadata.capture_date},
                                                              {"camera", &metadata.camera},
                                                              {"lidar", &metadata.lidar}};
  for (const auto& [key, value] : known) {
    if (metadata.extra.count(key) != 0) {
      return InvalidArgument("cannot write '" + path.string() + "': extra key '" + key + "' clashes with a field");
    }
    out << YAML::Key << key << YAML::Value << YAML::DoubleQuoted << *value;
  }
  for (const auto& [key, value] : metadata.extra) {
    if (key.empty()) return InvalidArgument("cannot write '" + path.string() + "': empty extra key");
    out << YAML::Key << YAML::DoubleQuoted << key << YAML::Value << YAML::DoubleQuoted << value;
  }
  out << YAML::EndMap;
  if (!out.good()) return InvalidArgument("cannot write '" + path.string() + "': " + out.GetLastError());
  std::ofstream file(path, std::ios::binary | std::ios::trunc);
  if (!file) return FailedPrecondition("cannot open '" + path.string() + "' for writing");
  file << out.c_str() << "\n";
  file.close();
  if (!file) return DataLoss("error while writing '" + path.string() + "'");
  return Status::Ok();
}

// ---------------------------------------------------------------- report

std::string SessionIssue::ToString() const {
  std::string s = severity == Severity::kError ? "error: " : "warning: ";
  s += file;
  if (line > 0) s += ":" + std::to_string(line);
  s += ": ";
  if (!field.empty()) s += "field " + field + ": ";
  return s + message;
}

size_t SessionReport::errors() const {
  return static_cast<size_t>(std::count_if(issues.begin(), issues.end(), [](const SessionIssue& i) {
    return i.severity == SessionIssue::Severity::kError;
  }));
}

size_t SessionReport::warnings() const { return issues.size() - errors(); }

std::string SessionReport::ToString() const {
  std::string s;
  for (const auto& issue : issues) s += issue.ToString() + "\n";
  return s;
}

// ---------------------------------------------------------------- session

std::optional<TimeNs> StampFromFileName(const std::filesystem::path& file) {
  const std::string name = file.filename().string();
  const size_t dot = name.find('.');
  if (dot == 0 || dot == std::string::npos || dot + 1 == name.size()) return std::nullopt;
  const bool digits = std::all_of(name.begin(), name.begin() + static_cast<long>(dot),
                                  [](unsigned char c) { return std::isdigit(c); });
  const bool ext = std::all_of(name.begin() + static_cast<long>(dot) + 1, name.end(),
                               [](unsigned char c) { return std::isalnum(c); });
  if (!digits || !ext) return std::nullopt;
  TimeNs stamp = 0;
  const auto [ptr, ec] = std::from_chars(name.data(), name.data() + dot, stamp);
  if (ec != std::errc() || ptr != name.data() + dot) return std::nullopt;
  return stamp;
}

Result<Image> Session::LoadImage(size_t i, bool grayscale) const {
  if (i >= images.size()) {
    return OutOfRange("image index " + std::to_string(i) + " out of range (session has " +
                      std::to_string(images.size()) + " images)");
  }
  return ReadImage(images[i].path, grayscale);
}

Result<PointCloud> Session::LoadScan(size_t i) const {
  if (i >= scans.size()) {
    return OutOfRange("scan index " + std::to_string(i) + " out of range (session has " +
                      std::to_string(scans.size()) + " scans)");
  }
  if (scan_source) return scan_source(i);
  return ReadPointCloud(scans[i].path);
}

Result<Session> LoadSession(const std::filesystem::path& root, const SessionLoadOptions& options,
                            SessionReport* report) {
  std::error_code ec;
  if (!fs::is_directory(root, ec)) {
    const std::string message = "session directory '" + root.string() + "' does not exist or is not a directory";
    if (report) report->issues = {{SessionIssue::Severity::kError, root.string(), 0, "", message}};
    return NotFound(message);
  }
  Checker check(root, options);
  Session session;
  session.root = root;

  // Trajectory (required) and ground truth (optional).
  bool trajectory_missing = false;
  if (const auto trajectory = check.LoadTrajectoryFile(kTrajectoryFile)) {
    session.trajectory = *trajectory;
  } else if (!fs::exists(fs::symlink_status(root / kTrajectoryFile, ec))) {
    check.Error(kTrajectoryFile, 0, "", "missing (every session needs its trajectory)");
    trajectory_missing = true;
  }
  if (fs::exists(fs::symlink_status(root / kGroundTruthFile, ec))) {
    session.ground_truth = check.LoadTrajectoryFile(kGroundTruthFile);
  }

  // Calibration and metadata.
  if (const auto path = check.TopLevelFile(kCalibrationFile)) {
    auto calibration = ReadCalibration(*path);
    if (calibration.ok()) {
      session.calibration = *calibration;
    } else {
      check.ErrorFromStatus(kCalibrationFile, *path, calibration.status());
    }
  }
  if (const auto path = check.TopLevelFile(kMetadataFile)) {
    auto metadata = ReadMetadata(*path);
    if (metadata.ok()) {
      session.metadata = *metadata;
    } else {
      check.ErrorFromStatus(kMetadataFile, *path, metadata.status());
    }
  }

  // Images: names, span, headers against the calibration.
  session.images = check.ListStampedFiles("images", {".png", ".jpg", ".jpeg"});
  if (!session.images.empty() && !fs::exists(fs::symlink_status(root / kCalibrationFile, ec))) {
    check.Error(kCalibrationFile, 0, "", "missing, but the session has " + std::to_string(session.images.size()) +
                                              " images (a calibration is required with images)");
  }
  check.CheckSpan(session.images, "images", session.trajectory);
  if (options.check_image_headers) {
    std::erase_if(session.images, [&](const StampedFile& f) {
      const std::string file = "images/" + f.path.filename().string();
      const auto size = ProbeImageSize(f.path);
      if (!size.ok()) {
        check.ErrorFromStatus(file, f.path, size.status());
        return true;
      }
      if (!session.calibration) return false;
      const CameraIntrinsics& cam = session.calibration->camera;
      if (size->width == cam.width && size->height == cam.height) return false;
      check.Error(file, 0, size->width != cam.width ? "image_width" : "image_height",
                  "image is " + std::to_string(size->width) + "x" + std::to_string(size->height) +
                      " but calibration.yaml says " + std::to_string(cam.width) + "x" + std::to_string(cam.height));
      return true;
    });
  }
  if (options.require_images && session.images.empty()) {
    check.Error("images/", 0, "", "no usable images (images are required)");
  }

  // Scans: names, span, contents.
  session.scans = check.ListStampedFiles("scans", {".pcd", ".ply", ".bin"});
  check.CheckSpan(session.scans, "scans", session.trajectory);
  if (options.check_scans) {
    std::erase_if(session.scans, [&](const StampedFile& f) {
      const std::string file = "scans/" + f.path.filename().string();
      const auto cloud = ReadPointCloud(f.path);
      if (!cloud.ok()) {
        check.ErrorFromStatus(file, f.path, cloud.status());
        return true;
      }
      if (cloud->empty()) {
        check.Error(file, 0, "", "scan has no points");
        return true;
      }
      return false;
    });
  }

  SessionReport result{std::move(check.issues)};
  const size_t errors = result.errors();
  std::string message;
  if (errors > 0) {
    size_t quoted = 0;
    for (const auto& issue : result.issues) {
      if (issue.severity != SessionIssue::Severity::kError || quoted == kMessageErrors) continue;
      message += (quoted++ ? "; " : "") + issue.ToString();
    }
    message = "session '" + root.string() + "' has " + std::to_string(errors) + " error(s): " + message;
    if (errors > kMessageErrors) message += "; ...";
  }
  if (report) *report = std::move(result);
  if (errors > 0) return trajectory_missing ? NotFound(message) : InvalidArgument(message);
  return session;
}

}  // namespace vlma
