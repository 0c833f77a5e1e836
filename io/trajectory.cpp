#include "io/trajectory.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <limits>
#include <sstream>
#include <string_view>
#include <variant>

#include <Eigen/SVD>

#include "core/se3.h"
#include "io/text.h"

namespace vlma {
namespace {

using io_internal::FormatSeconds;
using io_internal::IsSpace;
using io_internal::SplitWhitespace;
using io_internal::Trim;

constexpr double kQuaternionNormTolerance = 1e-3;
constexpr double kRotationTolerance = 1e-3;  // KITTI files carry ~7 significant digits

// ---------------------------------------------------------------- text helpers

/// 'path' for messages (built by appending: GCC 12 warns falsely on "'" + temporary).
std::string Quoted(const std::filesystem::path& path) {
  std::string s(1, '\'');
  s += path.string();
  s += '\'';
  return s;
}

Result<std::string> ReadTextFile(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return NotFound(Quoted(path) + "' does not exist");
  if (std::filesystem::is_directory(path, ec)) {
    return InvalidArgument(Quoted(path) + "' is a directory, expected a file");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open '" + path.string() + "'");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) return DataLoss("error while reading '" + path.string() + "'");
  return text;
}

Status WriteTextFile(const std::filesystem::path& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return FailedPrecondition("cannot open '" + path.string() + "' for writing");
  out.write(text.data(), static_cast<std::streamsize>(text.size()));
  out.close();
  if (!out) return DataLoss("error while writing '" + path.string() + "'");
  return Status::Ok();
}

/// Calls fn(line_number, line) for every line (without '\n' / '\r').
template <class Fn>
void ForEachLine(const std::string& text, Fn&& fn) {
  int number = 0;
  size_t start = 0;
  while (start < text.size()) {
    size_t end = text.find('\n', start);
    if (end == std::string::npos) end = text.size();
    std::string_view line(text.data() + start, end - start);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    fn(++number, line);
    start = end + 1;
  }
}

bool IsBlankOrComment(std::string_view line) {
  line = Trim(line);
  return line.empty() || line.front() == '#';
}

std::vector<std::string_view> SplitCommas(std::string_view line) {
  std::vector<std::string_view> tokens;
  size_t start = 0;
  while (true) {
    const size_t comma = line.find(',', start);
    tokens.push_back(Trim(line.substr(start, comma == std::string_view::npos ? comma : comma - start)));
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
  return tokens;
}

std::string Quote(std::string_view s) {
  constexpr size_t kMax = 40;
  std::string q(1, '\'');
  q += s.substr(0, kMax);
  q += s.size() > kMax ? "...'" : "'";
  return q;
}

/// A finite double, or an error message ("not a number 'abc'").
std::variant<double, std::string> ParseFinite(std::string_view s) {
  std::string_view digits = s;
  if (!digits.empty() && digits.front() == '+') digits.remove_prefix(1);
  double v = 0;
  const auto [ptr, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), v);
  if (digits.empty() || ec != std::errc() || ptr != digits.data() + digits.size()) {
    return "not a number " + Quote(s);
  }
  if (!std::isfinite(v)) return "not a finite number " + Quote(s);
  return v;
}

/// Exact decimal -> integer conversion: value(s) * 10^scale, rounded half away from zero.
/// Accepts "[+-]digits[.digits][e[+-]digits]". No floating point is involved, so
/// "1600000000.123456789" with scale 9 is exactly 1600000000123456789.
std::variant<std::int64_t, std::string> ParseDecimalScaled(std::string_view s, int scale) {
  const std::string bad = "not a timestamp " + Quote(s);
  size_t i = 0;
  bool negative = false;
  if (i < s.size() && (s[i] == '+' || s[i] == '-')) negative = s[i++] == '-';
  std::string mantissa;
  long point = -1;
  for (; i < s.size() && s[i] != 'e' && s[i] != 'E'; ++i) {
    if (s[i] >= '0' && s[i] <= '9') {
      mantissa += s[i];
    } else if (s[i] == '.' && point < 0) {
      point = static_cast<long>(mantissa.size());
    } else {
      return bad;
    }
  }
  if (mantissa.empty()) return bad;
  if (point < 0) point = static_cast<long>(mantissa.size());
  long exponent = 0;
  if (i < s.size()) {  // exponent part
    ++i;
    bool exp_negative = false;
    if (i < s.size() && (s[i] == '+' || s[i] == '-')) exp_negative = s[i++] == '-';
    if (i == s.size() || s.size() - i > 5) return bad;
    for (; i < s.size(); ++i) {
      if (s[i] < '0' || s[i] > '9') return bad;
      exponent = exponent * 10 + (s[i] - '0');
    }
    if (exp_negative) exponent = -exponent;
  }
  // Digits of the integer result: mantissa[0 .. keep) followed by zeros when keep > size.
  const long keep = point + exponent + scale;
  const std::uint64_t limit =
      static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max()) + (negative ? 1 : 0);
  std::uint64_t value = 0;
  for (long k = 0; k < keep; ++k) {
    const int digit = k < static_cast<long>(mantissa.size()) ? mantissa[k] - '0' : 0;
    if (value > (limit - digit) / 10) return "timestamp " + Quote(s) + " overflows int64 nanoseconds";
    value = value * 10 + digit;
  }
  if (keep >= 0 && keep < static_cast<long>(mantissa.size()) && mantissa[keep] >= '5') {
    if (value == limit) return "timestamp " + Quote(s) + " overflows int64 nanoseconds";
    ++value;
  }
  if (negative) return static_cast<std::int64_t>(0 - value);
  return static_cast<std::int64_t>(value);
}

/// Shortest text that reads back as exactly `v`.
void AppendNumber(std::string& out, double v) {
  char buf[32];
  const auto [ptr, ec] = std::to_chars(buf, buf + sizeof(buf), v);
  out.append(buf, ec == std::errc() ? ptr : buf);
}

std::string FieldMessage(const std::string& source, int line, const std::string& field,
                         const std::string& message) {
  std::string s = source + ":" + std::to_string(line) + ": ";
  if (!field.empty()) s += "field '" + field + "': ";
  return s + message;
}

Status IssuesToStatus(const std::string& source, const std::vector<TrajectoryIssue>& issues) {
  const TrajectoryIssue& first = issues.front();
  std::string message = FieldMessage(source, first.line, first.field, first.message);
  if (issues.size() > 1) message += " (and " + std::to_string(issues.size() - 1) + " more problems)";
  return InvalidArgument(message);
}

// ---------------------------------------------------------------- pose helpers

/// Projects a nearly orthonormal matrix onto SO(3); nullopt when it is clearly not a rotation.
std::optional<Eigen::Matrix3d> NearestRotation(const Eigen::Matrix3d& R) {
  if (!R.allFinite()) return std::nullopt;
  const double error = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (error > kRotationTolerance || R.determinant() <= 0) return std::nullopt;
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(R, Eigen::ComputeFullU | Eigen::ComputeFullV);
  return Eigen::Matrix3d(svd.matrixU() * svd.matrixV().transpose());
}

struct StampedPose {
  TimeNs stamp = 0;
  Pose pose;
};
using LineResult = std::variant<StampedPose, TrajectoryIssue>;

/// TUM stores quaternions x y z w, EuRoC w x y z.
enum class QuaternionOrder { kXyzw, kWxyz };

/// Parses columns 1..7 (position, then the quaternion in `order`) of a stamped pose line.
LineResult ParsePoseColumns(int line, TimeNs stamp, const std::vector<std::string_view>& cols,
                            QuaternionOrder order) {
  static constexpr std::array<const char*, 7> kTumNames = {"tx", "ty", "tz", "qx", "qy", "qz", "qw"};
  static constexpr std::array<const char*, 7> kEurocNames = {"px", "py", "pz", "qw", "qx", "qy", "qz"};
  const auto& names = order == QuaternionOrder::kXyzw ? kTumNames : kEurocNames;
  std::array<double, 7> v{};
  for (size_t k = 0; k < 7; ++k) {
    auto parsed = ParseFinite(cols[k + 1]);
    if (auto* err = std::get_if<std::string>(&parsed)) return TrajectoryIssue{line, names[k], *err};
    v[k] = std::get<double>(parsed);
  }
  const Eigen::Quaterniond q = order == QuaternionOrder::kXyzw ? Eigen::Quaterniond(v[6], v[3], v[4], v[5])
                                                               : Eigen::Quaterniond(v[3], v[4], v[5], v[6]);
  const double norm = q.norm();
  if (std::abs(norm - 1.0) > kQuaternionNormTolerance) {
    char buf[64];
    std::snprintf(buf, sizeof(buf), "not unit length (norm %.6g)", norm);
    return TrajectoryIssue{line, "quaternion", buf};
  }
  return StampedPose{stamp, MakePose(Eigen::Vector3d(v[0], v[1], v[2]), q)};
}

/// Appends samples while keeping stamps strictly increasing; bad ones become issues.
class TrajectoryBuilder {
 public:
  explicit TrajectoryBuilder(std::vector<TrajectoryIssue>* issues) : issues_(issues) {}

  void Add(int line, LineResult result) {
    if (auto* issue = std::get_if<TrajectoryIssue>(&result)) {
      issues_->push_back(std::move(*issue));
      return;
    }
    auto& sample = std::get<StampedPose>(result);
    if (!trajectory_.empty() && sample.stamp <= trajectory_.stamps.back()) {
      const std::string other = std::to_string(last_line_);
      issues_->push_back(
          sample.stamp == trajectory_.stamps.back()
              ? TrajectoryIssue{line, "timestamp",
                                "duplicate timestamp " + FormatSeconds(sample.stamp) +
                                    " (also at line " + other + ")"}
              : TrajectoryIssue{line, "timestamp",
                                "timestamp " + FormatSeconds(sample.stamp) + " is not after " +
                                    FormatSeconds(trajectory_.stamps.back()) + " at line " + other +
                                    " (timestamps must increase)"});
      return;
    }
    trajectory_.stamps.push_back(sample.stamp);
    trajectory_.poses.push_back(sample.pose);
    last_line_ = line;
  }
  Trajectory Take() { return std::move(trajectory_); }

 private:
  std::vector<TrajectoryIssue>* issues_;
  Trajectory trajectory_;
  int last_line_ = 0;
};

LineResult ParseTumLine(int line, std::string_view text) {
  const auto cols = SplitWhitespace(text);
  if (cols.size() != 8) {
    return TrajectoryIssue{line, "", "expected 8 columns 't tx ty tz qx qy qz qw', got " +
                                         std::to_string(cols.size())};
  }
  auto stamp = ParseDecimalScaled(cols[0], 9);
  if (auto* err = std::get_if<std::string>(&stamp)) return TrajectoryIssue{line, "timestamp", *err};
  return ParsePoseColumns(line, std::get<std::int64_t>(stamp), cols, QuaternionOrder::kXyzw);
}

LineResult ParseEurocLine(int line, std::string_view text) {
  const auto cols = SplitCommas(text);
  if (cols.size() < 8) {
    return TrajectoryIssue{line, "", "expected at least 8 columns 'ts, px, py, pz, qw, qx, qy, qz', got " +
                                         std::to_string(cols.size())};
  }
  auto stamp = ParseDecimalScaled(cols[0], 0);
  if (auto* err = std::get_if<std::string>(&stamp)) return TrajectoryIssue{line, "timestamp", *err};
  return ParsePoseColumns(line, std::get<std::int64_t>(stamp), cols, QuaternionOrder::kWxyz);
}

/// 12 numbers "r00 r01 r02 tx r10 ... tz" -> pose, or an issue naming the field.
std::variant<Pose, TrajectoryIssue> ParseMatrix3x4(int line, const std::vector<std::string_view>& cols,
                                                    const std::string& prefix) {
  if (cols.size() != 12) {
    return TrajectoryIssue{line, "", "expected 12 numbers (3x4 row-major), got " + std::to_string(cols.size())};
  }
  Eigen::Matrix<double, 3, 4> M;
  for (int k = 0; k < 12; ++k) {
    auto parsed = ParseFinite(cols[k]);
    if (auto* err = std::get_if<std::string>(&parsed)) {
      return TrajectoryIssue{line, prefix + std::to_string(k / 4) + std::to_string(k % 4), *err};
    }
    M(k / 4, k % 4) = std::get<double>(parsed);
  }
  const auto R = NearestRotation(M.leftCols<3>());
  if (!R) return TrajectoryIssue{line, "rotation", "the 3x3 block is not a rotation matrix"};
  Pose T = Pose::Identity();
  T.linear() = *R;
  T.translation() = M.col(3);
  return T;
}

void AppendPoseMatrix(std::string& out, const Pose& T) {
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) {
      if (r + c > 0) out += ' ';
      AppendNumber(out, T.matrix()(r, c));
    }
  }
  out += '\n';
}

/// Quaternion of T with w >= 0 (the canonical sign).
Eigen::Quaterniond CanonicalQuaternion(const Pose& T) {
  Eigen::Quaterniond q(T.linear());
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  return q;
}

}  // namespace

// ---------------------------------------------------------------- Trajectory

Result<Pose> Trajectory::At(TimeNs t) const {
  if (empty()) return FailedPrecondition("pose at t = " + FormatSeconds(t) + " s requested from an empty trajectory");
  if (t < begin_time() || t > end_time()) {
    return OutOfRange("t = " + FormatSeconds(t) + " s is outside the trajectory span [" +
                      FormatSeconds(begin_time()) + ", " + FormatSeconds(end_time()) + "] s");
  }
  const auto it = std::lower_bound(stamps.begin(), stamps.end(), t);
  const size_t i = static_cast<size_t>(it - stamps.begin());
  if (*it == t) return poses[i];
  // stamps[i - 1] < t < stamps[i]; differences are exact integers.
  const double alpha = static_cast<double>(t - stamps[i - 1]) / static_cast<double>(stamps[i] - stamps[i - 1]);
  return Interpolate(poses[i - 1], poses[i], alpha);
}

size_t Trajectory::NearestIndex(TimeNs t) const {
  const auto it = std::lower_bound(stamps.begin(), stamps.end(), t);
  if (it == stamps.begin()) return 0;
  if (it == stamps.end()) return stamps.size() - 1;
  const size_t i = static_cast<size_t>(it - stamps.begin());
  // Compare distances without overflow: both are non-negative.
  const std::uint64_t after = static_cast<std::uint64_t>(stamps[i]) - static_cast<std::uint64_t>(t);
  const std::uint64_t before = static_cast<std::uint64_t>(t) - static_cast<std::uint64_t>(stamps[i - 1]);
  return before <= after ? i - 1 : i;
}

double Trajectory::PathLength() const {
  double length = 0;
  for (size_t i = 1; i < poses.size(); ++i) {
    length += (poses[i].translation() - poses[i - 1].translation()).norm();
  }
  return length;
}

Status Trajectory::Validate() const {
  if (stamps.size() != poses.size()) {
    return InvalidArgument("trajectory has " + std::to_string(stamps.size()) + " stamps but " +
                           std::to_string(poses.size()) + " poses");
  }
  for (size_t i = 1; i < stamps.size(); ++i) {
    if (stamps[i] <= stamps[i - 1]) {
      return InvalidArgument("trajectory stamps must increase: stamp " + std::to_string(i) + " (" +
                             FormatSeconds(stamps[i]) + ") is not after stamp " + std::to_string(i - 1) +
                             " (" + FormatSeconds(stamps[i - 1]) + ")");
    }
  }
  for (size_t i = 0; i < poses.size(); ++i) {
    if (!IsValidPose(poses[i])) {
      return InvalidArgument("trajectory pose " + std::to_string(i) + " (t = " + FormatSeconds(stamps[i]) +
                             ") is not a finite rigid transform");
    }
  }
  return Status::Ok();
}

// ---------------------------------------------------------------- TUM

Trajectory ParseTumLenient(const std::string& text, std::vector<TrajectoryIssue>* issues) {
  std::vector<TrajectoryIssue> local;
  if (issues == nullptr) issues = &local;
  TrajectoryBuilder builder(issues);
  ForEachLine(text, [&](int line, std::string_view s) {
    if (!IsBlankOrComment(s)) builder.Add(line, ParseTumLine(line, s));
  });
  return builder.Take();
}

Result<Trajectory> ParseTum(const std::string& text, const std::string& source_name) {
  std::vector<TrajectoryIssue> issues;
  Trajectory trajectory = ParseTumLenient(text, &issues);
  if (!issues.empty()) return IssuesToStatus(source_name, issues);
  if (trajectory.empty()) return InvalidArgument(source_name + ": no poses");
  return trajectory;
}

Result<Trajectory> ReadTum(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(const std::string text, ReadTextFile(path));
  return ParseTum(text, path.string());
}

Status WriteTum(const std::filesystem::path& path, const Trajectory& trajectory) {
  VLMA_RETURN_IF_ERROR(trajectory.Validate().WithContext("cannot write '" + path.string() + "'"));
  std::string out = "# timestamp tx ty tz qx qy qz qw\n";
  for (size_t i = 0; i < trajectory.size(); ++i) {
    const Pose& T = trajectory.poses[i];
    const Eigen::Quaterniond q = CanonicalQuaternion(T);
    out += FormatSeconds(trajectory.stamps[i]);
    for (double v : {T.translation().x(), T.translation().y(), T.translation().z(), q.x(), q.y(), q.z(), q.w()}) {
      out += ' ';
      AppendNumber(out, v);
    }
    out += '\n';
  }
  return WriteTextFile(path, out);
}

// ---------------------------------------------------------------- KITTI

Result<Trajectory> ReadKitti(const std::filesystem::path& path,
                             const std::optional<std::filesystem::path>& times_path,
                             const std::optional<Pose>& T_cam0_lidar) {
  VLMA_ASSIGN_OR_RETURN(const std::string text, ReadTextFile(path));
  const std::string source = path.string();
  std::vector<Pose> poses;
  std::vector<TrajectoryIssue> issues;
  ForEachLine(text, [&](int line, std::string_view s) {
    if (IsBlankOrComment(s)) return;
    auto parsed = ParseMatrix3x4(line, SplitWhitespace(s), "m");
    if (auto* issue = std::get_if<TrajectoryIssue>(&parsed)) {
      issues.push_back(std::move(*issue));
    } else {
      poses.push_back(std::get<Pose>(parsed));
    }
  });
  if (!issues.empty()) return IssuesToStatus(source, issues);
  if (poses.empty()) return InvalidArgument(source + ": no poses");

  std::vector<TimeNs> stamps;
  if (times_path) {
    VLMA_ASSIGN_OR_RETURN(const std::string times_text, ReadTextFile(*times_path));
    TrajectoryBuilder builder(&issues);  // reuses the monotonic checks on identity poses
    ForEachLine(times_text, [&](int line, std::string_view s) {
      if (IsBlankOrComment(s)) return;
      const auto cols = SplitWhitespace(s);
      if (cols.size() != 1) {
        builder.Add(line, TrajectoryIssue{line, "", "expected one timestamp (seconds), got " +
                                                        std::to_string(cols.size()) + " columns"});
        return;
      }
      auto stamp = ParseDecimalScaled(cols[0], 9);
      if (auto* err = std::get_if<std::string>(&stamp)) {
        builder.Add(line, TrajectoryIssue{line, "timestamp", *err});
      } else {
        builder.Add(line, StampedPose{std::get<std::int64_t>(stamp), Pose::Identity()});
      }
    });
    if (!issues.empty()) return IssuesToStatus(times_path->string(), issues);
    stamps = builder.Take().stamps;
    if (stamps.size() != poses.size()) {
      return InvalidArgument(times_path->string() + " has " + std::to_string(stamps.size()) +
                             " timestamps but " + source + " has " + std::to_string(poses.size()) + " poses");
    }
  } else {
    for (size_t i = 0; i < poses.size(); ++i) stamps.push_back(static_cast<TimeNs>(i) * 100000000);
  }

  Trajectory trajectory;
  trajectory.stamps = std::move(stamps);
  trajectory.poses = std::move(poses);
  if (T_cam0_lidar) {
    const Pose Tr_inv = T_cam0_lidar->inverse();
    for (Pose& P : trajectory.poses) P = Tr_inv * P * *T_cam0_lidar;
  }
  return trajectory;
}

Status WriteKitti(const std::filesystem::path& path, const Trajectory& trajectory) {
  VLMA_RETURN_IF_ERROR(trajectory.Validate().WithContext("cannot write '" + path.string() + "'"));
  std::string out;
  for (const Pose& T : trajectory.poses) AppendPoseMatrix(out, T);
  return WriteTextFile(path, out);
}

Result<Pose> ReadKittiVeloToCam(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(const std::string text, ReadTextFile(path));
  std::optional<std::variant<Pose, TrajectoryIssue>> found;
  ForEachLine(text, [&](int line, std::string_view s) {
    s = Trim(s);
    for (std::string_view key : {"Tr:", "Tr_velo_to_cam:"}) {
      if (!found && s.substr(0, key.size()) == key) {
        found = ParseMatrix3x4(line, SplitWhitespace(s.substr(key.size())), "Tr");
      }
    }
  });
  if (!found) return InvalidArgument(path.string() + ": no 'Tr:' or 'Tr_velo_to_cam:' line");
  if (auto* issue = std::get_if<TrajectoryIssue>(&*found)) return IssuesToStatus(path.string(), {*issue});
  return std::get<Pose>(*found);
}

// ---------------------------------------------------------------- EuRoC

Result<Trajectory> ReadEuroc(const std::filesystem::path& path) {
  VLMA_ASSIGN_OR_RETURN(const std::string text, ReadTextFile(path));
  std::vector<TrajectoryIssue> issues;
  TrajectoryBuilder builder(&issues);
  ForEachLine(text, [&](int line, std::string_view s) {
    if (!IsBlankOrComment(s)) builder.Add(line, ParseEurocLine(line, s));
  });
  if (!issues.empty()) return IssuesToStatus(path.string(), issues);
  Trajectory trajectory = builder.Take();
  if (trajectory.empty()) return InvalidArgument(path.string() + ": no poses");
  return trajectory;
}

Status WriteEuroc(const std::filesystem::path& path, const Trajectory& trajectory) {
  VLMA_RETURN_IF_ERROR(trajectory.Validate().WithContext("cannot write '" + path.string() + "'"));
  std::string out = "#timestamp [ns],p_x [m],p_y [m],p_z [m],q_w [],q_x [],q_y [],q_z []\n";
  for (size_t i = 0; i < trajectory.size(); ++i) {
    const Pose& T = trajectory.poses[i];
    const Eigen::Quaterniond q = CanonicalQuaternion(T);
    out += std::to_string(trajectory.stamps[i]);
    for (double v : {T.translation().x(), T.translation().y(), T.translation().z(), q.w(), q.x(), q.y(), q.z()}) {
      out += ',';
      AppendNumber(out, v);
    }
    out += '\n';
  }
  return WriteTextFile(path, out);
}

// ---------------------------------------------------------------- dispatch

Result<Trajectory> ReadTrajectory(const std::filesystem::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  if (ext == ".csv") return ReadEuroc(path);
  if (ext == ".tum") return ReadTum(path);
  if (ext != ".txt") {
    return InvalidArgument(Quoted(path) + "': unknown trajectory extension '" + ext +
                           "' (expected .tum, .txt or .csv)");
  }
  VLMA_ASSIGN_OR_RETURN(const std::string text, ReadTextFile(path));
  std::optional<size_t> columns;
  ForEachLine(text, [&](int, std::string_view s) {
    if (!columns && !IsBlankOrComment(s)) columns = SplitWhitespace(s).size();
  });
  if (!columns) return InvalidArgument(path.string() + ": no poses");
  if (*columns == 8) return ParseTum(text, path.string());
  if (*columns == 12) return ReadKitti(path);
  return InvalidArgument(path.string() + ": first data line has " + std::to_string(*columns) +
                         " columns; expected 8 (TUM) or 12 (KITTI)");
}

}  // namespace vlma
