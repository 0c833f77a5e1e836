#include "server/convert.h"

#include <google/protobuf/util/json_util.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>

#include "core/se3.h"
#include "io/covariance.h"
#include "server/status_map.h"

namespace vlma::server {
namespace {

/// Days from 1970-01-01 to y-m-d (proleptic Gregorian; Howard Hinnant's algorithm).
std::int64_t DaysFromCivil(std::int64_t y, unsigned m, unsigned d) {
  y -= m <= 2;
  const std::int64_t era = (y >= 0 ? y : y - 399) / 400;
  const auto yoe = static_cast<unsigned>(y - era * 400);
  const unsigned doy = (153 * (m + (m > 2 ? -3 : 9)) + 2) / 5 + d - 1;
  const unsigned doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  return era * 146097 + static_cast<std::int64_t>(doe) - 719468;
}

/// "YYYY-MM-DD[THH:MM[:SS]][Z]" -> Unix ns (UTC); nullopt when it does not parse.
std::optional<std::int64_t> ParseIsoDate(const std::string& s) {
  int y = 0, mo = 0, d = 0, h = 0, mi = 0, sec = 0;
  int consumed = 0;
  if (std::sscanf(s.c_str(), "%4d-%2d-%2d%n", &y, &mo, &d, &consumed) != 3 || consumed != 10) return std::nullopt;
  std::string rest = s.substr(10);
  if (!rest.empty() && (rest[0] == 'T' || rest[0] == ' ')) {
    int n = 0;
    if (std::sscanf(rest.c_str() + 1, "%2d:%2d%n", &h, &mi, &n) != 2 || n != 5) return std::nullopt;
    rest = rest.substr(6);
    if (!rest.empty() && rest[0] == ':') {
      if (std::sscanf(rest.c_str() + 1, "%2d%n", &sec, &n) != 1 || n != 2) return std::nullopt;
      rest = rest.substr(3);
    }
  }
  if (!rest.empty() && rest != "Z") return std::nullopt;
  if (mo < 1 || mo > 12 || d < 1 || d > 31 || h > 23 || mi > 59 || sec > 60) return std::nullopt;
  const std::int64_t days = DaysFromCivil(y, static_cast<unsigned>(mo), static_cast<unsigned>(d));
  return ((days * 24 + h) * 60 + mi) * 60 * 1000000000LL + static_cast<std::int64_t>(sec) * 1000000000LL;
}

}  // namespace

v1::Pose ToProto(const Pose& pose) {
  v1::Pose p;
  const Eigen::Vector3d t = pose.translation();
  Eigen::Quaterniond q(pose.rotation());
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();  // one canonical sign
  p.set_x(t.x());
  p.set_y(t.y());
  p.set_z(t.z());
  p.set_qx(q.x());
  p.set_qy(q.y());
  p.set_qz(q.z());
  p.set_qw(q.w());
  return p;
}

Result<Pose> FromProto(const v1::Pose& p, const std::string& field) {
  const double v[7] = {p.x(), p.y(), p.z(), p.qx(), p.qy(), p.qz(), p.qw()};
  for (double x : v) {
    if (!std::isfinite(x)) return InvalidArgument(field + ": non-finite pose value");
  }
  const Eigen::Quaterniond q(p.qw(), p.qx(), p.qy(), p.qz());
  if (std::abs(q.norm() - 1.0) > 1e-3) {
    return InvalidArgument(field + ": quaternion norm " + std::to_string(q.norm()) + " is not 1");
  }
  return MakePose(Eigen::Vector3d(p.x(), p.y(), p.z()), q);
}

google::protobuf::Timestamp TimestampFromNs(std::int64_t unix_ns) {
  google::protobuf::Timestamp t;
  std::int64_t s = unix_ns / 1000000000LL, n = unix_ns % 1000000000LL;
  if (n < 0) {
    n += 1000000000LL;
    --s;
  }
  t.set_seconds(s);
  t.set_nanos(static_cast<int>(n));
  return t;
}

v1::SessionState ToProto(AlignmentState state) {
  switch (state) {
    case AlignmentState::kPending: return v1::SESSION_STATE_PENDING;
    case AlignmentState::kRoot: return v1::SESSION_STATE_ROOT;
    case AlignmentState::kAligned: return v1::SESSION_STATE_ALIGNED;
    case AlignmentState::kNoOverlap: return v1::SESSION_STATE_NO_OVERLAP;
    case AlignmentState::kFailed: return v1::SESSION_STATE_FAILED;
  }
  return v1::SESSION_STATE_UNSPECIFIED;
}

v1::PoseSupportStatus ToProto(SupportStatus status) {
  switch (status) {
    case SupportStatus::kSupported: return v1::POSE_SUPPORT_STATUS_SUPPORTED;
    case SupportStatus::kExtrapolated: return v1::POSE_SUPPORT_STATUS_EXTRAPOLATED;
    case SupportStatus::kUnsupported: return v1::POSE_SUPPORT_STATUS_UNSUPPORTED;
  }
  return v1::POSE_SUPPORT_STATUS_UNSPECIFIED;
}

v1::PoseUncertainty ToProto(const Eigen::Matrix<double, 6, 6>& c) {
  v1::PoseUncertainty out;
  const auto sigma = [&](int k) { return std::sqrt(std::max(0.0, c(k, k))); };
  constexpr double kDeg = 180.0 / M_PI;
  out.set_sigma_x_m(sigma(0));
  out.set_sigma_y_m(sigma(1));
  out.set_sigma_z_m(sigma(2));
  out.set_sigma_rx_deg(sigma(3) * kDeg);
  out.set_sigma_ry_deg(sigma(4) * kDeg);
  out.set_sigma_rz_deg(sigma(5) * kDeg);
  out.set_sigma_position_m(PositionSigmaM(c));
  out.set_sigma_rotation_deg(RotationSigmaDeg(c));
  for (int r = 0; r < 6; ++r) {
    for (int col = r; col < 6; ++col) out.add_covariance(c(r, col));
  }
  return out;
}

v1::PoseSupport ToProto(const PoseSupport& support) {
  v1::PoseSupport out;
  out.set_status(ToProto(support.status));
  out.set_gap_s(std::isfinite(support.gap_s) ? support.gap_s : -1.0);
  out.set_sigma_m(std::isfinite(support.sigma_m) ? support.sigma_m : -1.0);
  return out;
}

v1::JobState ToProto(JobState state) {
  switch (state) {
    case JobState::kQueued: return v1::JOB_STATE_QUEUED;
    case JobState::kRunning: return v1::JOB_STATE_RUNNING;
    case JobState::kSucceeded: return v1::JOB_STATE_SUCCEEDED;
    case JobState::kFailed: return v1::JOB_STATE_FAILED;
    case JobState::kCancelled: return v1::JOB_STATE_CANCELLED;
    case JobState::kInterrupted: return v1::JOB_STATE_INTERRUPTED;
  }
  return v1::JOB_STATE_UNSPECIFIED;
}

Result<std::optional<JobState>> FromProto(v1::JobState state) {
  switch (state) {
    case v1::JOB_STATE_UNSPECIFIED: return std::optional<JobState>();
    case v1::JOB_STATE_QUEUED: return std::optional<JobState>(JobState::kQueued);
    case v1::JOB_STATE_RUNNING: return std::optional<JobState>(JobState::kRunning);
    case v1::JOB_STATE_SUCCEEDED: return std::optional<JobState>(JobState::kSucceeded);
    case v1::JOB_STATE_FAILED: return std::optional<JobState>(JobState::kFailed);
    case v1::JOB_STATE_CANCELLED: return std::optional<JobState>(JobState::kCancelled);
    case v1::JOB_STATE_INTERRUPTED: return std::optional<JobState>(JobState::kInterrupted);
    default: break;
  }
  return InvalidArgument("unknown job state " + std::to_string(static_cast<int>(state)));
}

bool IsTerminal(JobState s) { return s != JobState::kQueued && s != JobState::kRunning; }
bool IsTerminal(v1::JobState s) {
  return s == v1::JOB_STATE_SUCCEEDED || s == v1::JOB_STATE_FAILED || s == v1::JOB_STATE_CANCELLED ||
         s == v1::JOB_STATE_INTERRUPTED;
}

std::int64_t CaptureTimeNs(const SessionRecord& session) {
  if (auto t = ParseIsoDate(session.metadata.capture_date)) return *t;
  return session.begin_time;
}

Status ValidateAssetName(const std::string& name, const std::string& field) {
  if (name.empty()) return InvalidArgument(field + " is required");
  if (name.size() > 64) return InvalidArgument(field + " '" + name + "' is longer than 64 characters");
  for (char c : name) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-';
    if (!ok) {
      return InvalidArgument(field + " '" + name + "' may only contain lower-case letters, digits, '.', '_' and '-'");
    }
  }
  if (!((name[0] >= 'a' && name[0] <= 'z') || (name[0] >= '0' && name[0] <= '9'))) {
    return InvalidArgument(field + " '" + name + "' must start with a letter or a digit");
  }
  return ValidateArchiveName(name, field);
}

v1::Asset ToProto(const AssetRecord& asset) {
  v1::Asset a;
  a.set_name(asset.name);
  a.set_display_name(asset.display_name);
  a.set_description(asset.description);
  *a.mutable_create_time() = TimestampFromNs(asset.created_at);
  a.set_session_count(static_cast<int>(asset.num_sessions));
  a.set_root_session_id(asset.frame_session_id);
  return a;
}

v1::Session ToProto(const SessionRecord& s, const std::string& asset_name, std::int64_t latest_job_id) {
  v1::Session out;
  out.set_session_id(s.id);
  out.set_asset(asset_name);
  out.set_name(s.name);
  out.set_state(ToProto(s.alignment_state));
  out.set_message(s.alignment_message);
  *out.mutable_capture_time() = TimestampFromNs(CaptureTimeNs(s));
  *out.mutable_create_time() = TimestampFromNs(s.created_at);
  out.set_start_ns(s.begin_time);
  out.set_end_ns(s.end_time);
  out.set_pose_count(static_cast<int>(s.num_poses));
  if (auto it = s.metadata.extra.find(kImageCountKey); it != s.metadata.extra.end()) {
    out.set_image_count(std::atoi(it->second.c_str()));
  }
  out.set_scan_count(static_cast<int>(s.num_scans));
  out.set_size_bytes(s.bytes);
  auto& m = *out.mutable_metadata();
  const auto put = [&m](const std::string& k, const std::string& v) {
    if (!v.empty()) m[k] = v;
  };
  put("asset", s.metadata.asset);
  put("capture_date", s.metadata.capture_date);
  put("camera", s.metadata.camera);
  put("lidar", s.metadata.lidar);
  for (const auto& [k, v] : s.metadata.extra) {
    if (k != kImageCountKey) put(k, v);
  }
  out.set_alignment_job_id(latest_job_id);
  return out;
}

std::string AlignParamsToJson(const v1::AlignSessionRequest& params) {
  v1::AlignSessionRequest p = params;
  p.set_session_id(0);
  std::string json;
  google::protobuf::util::JsonPrintOptions o;
  o.preserve_proto_field_names = true;
  (void)google::protobuf::util::MessageToJsonString(p, &json, o);
  return json;
}

Result<v1::AlignSessionRequest> AlignParamsFromJson(const std::string& json, std::int64_t job_id) {
  v1::AlignSessionRequest p;
  const auto s = google::protobuf::util::JsonStringToMessage(json, &p);
  if (!s.ok()) {
    return DataLoss("job " + std::to_string(job_id) + ": stored params do not parse: " + std::string(s.message()));
  }
  return p;
}

int ErrorCodeOfMessage(const std::string& message) {
  for (int c = static_cast<int>(StatusCode::kCancelled); c <= static_cast<int>(StatusCode::kInternal); ++c) {
    const auto code = static_cast<StatusCode>(c);
    const std::string prefix = std::string(StatusCodeName(code)) + ": ";
    if (message.rfind(prefix, 0) == 0) return static_cast<int>(ToGrpcStatus(Status(code, "x")).error_code());
  }
  return 0;
}

v1::Job ToProto(const JobRecord& job) {
  v1::Job out;
  out.set_job_id(job.id);
  out.set_session_id(job.session_id);
  auto params = AlignParamsFromJson(job.params, job.id);
  out.set_method(params.ok() ? params->method() : std::string());
  out.set_state(ToProto(job.state));
  out.set_stage(job.stage);
  out.set_percent(job.percent);
  out.set_message(job.message);
  out.set_error_code(job.state == JobState::kFailed ? ErrorCodeOfMessage(job.message) : 0);
  *out.mutable_create_time() = TimestampFromNs(job.created_at);
  if (job.started_at > 0) *out.mutable_start_time() = TimestampFromNs(job.started_at);
  if (job.finished_at > 0) *out.mutable_end_time() = TimestampFromNs(job.finished_at);
  return out;
}

std::string ToTumText(const Trajectory& trajectory) {
  std::string out = "# timestamp tx ty tz qx qy qz qw\n";
  char line[256];
  for (size_t i = 0; i < trajectory.size(); ++i) {
    const TimeNs t = trajectory.stamps[i];
    const v1::Pose p = ToProto(trajectory.poses[i]);
    const char* sign = t < 0 ? "-" : "";
    const std::int64_t a = t < 0 ? -t : t;
    std::snprintf(line, sizeof line, "%s%lld.%09lld %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", sign,
                  static_cast<long long>(a / 1000000000LL), static_cast<long long>(a % 1000000000LL), p.x(), p.y(),
                  p.z(), p.qx(), p.qy(), p.qz(), p.qw());
    out += line;
  }
  return out;
}

}  // namespace vlma::server
