#pragma once
/// Conversions between archive / engine values (storage/archive.h, core/types.h) and the
/// vlma.v1 protobuf messages. Pure functions (no archive access); thread-safe.
/// Frames are carried through unchanged: a Pose converts to a vlma.v1.Pose of the same
/// transform (translation metres, Hamilton quaternion xyzw).

#include <google/protobuf/timestamp.pb.h>

#include <cstdint>
#include <map>
#include <optional>
#include <string>

#include "core/status.h"
#include "core/types.h"
#include "storage/archive.h"
#include "vlma/v1/vlma.pb.h"

namespace vlma::server {

v1::Pose ToProto(const Pose& pose);
/// INVALID_ARGUMENT naming `field` for non-finite values or a quaternion whose norm is not
/// within 1e-3 of 1 (it is renormalised otherwise).
Result<Pose> FromProto(const v1::Pose& pose, const std::string& field);

/// Unix nanoseconds (system clock) -> Timestamp.
google::protobuf::Timestamp TimestampFromNs(std::int64_t unix_ns);

v1::SessionState ToProto(AlignmentState state);
v1::PoseSupportStatus ToProto(SupportStatus status);
/// Infinite gap / unknown sigma become -1.
v1::PoseSupport ToProto(const PoseSupport& support);
/// Sigmas (m, deg), their summaries and the 21 upper-triangle entries of a pose covariance
/// (io/covariance.h conventions).
v1::PoseUncertainty ToProto(const Eigen::Matrix<double, 6, 6>& covariance);
v1::JobState ToProto(JobState state);
/// UNSPECIFIED -> nullopt; unknown numbers -> INVALID_ARGUMENT.
Result<std::optional<JobState>> FromProto(v1::JobState state);
bool IsTerminal(JobState state);  ///< succeeded, failed, cancelled, interrupted
bool IsTerminal(v1::JobState state);

/// Session capture time: metadata capture_date (ISO 8601 "YYYY-MM-DD", optionally
/// "THH:MM[:SS]" and "Z"; read as UTC) when it parses, else the first trajectory stamp
/// (the session clock read as Unix time).
std::int64_t CaptureTimeNs(const SessionRecord& session);

/// Asset name rule of the API (proto "Asset names"): 1-64 of [a-z0-9._-], first a letter
/// or digit. INVALID_ARGUMENT naming `field`.
Status ValidateAssetName(const std::string& name, const std::string& field);

v1::Asset ToProto(const AssetRecord& asset);

/// SessionMetadata::extra key under which ingest records the number of images of a session
/// (the archive has no column for it); hidden from Session.metadata.
inline constexpr const char* kImageCountKey = "x-vlma-image-count";

/// `latest_job_id`: the session's newest alignment job, 0 if none.
v1::Session ToProto(const SessionRecord& session, const std::string& asset_name, std::int64_t latest_job_id);

/// Job params as stored in the archive: the proto3 JSON of an AlignSessionRequest without
/// session_id (method resolved + options). Parse errors are DATA_LOSS naming the job.
std::string AlignParamsToJson(const v1::AlignSessionRequest& params);
Result<v1::AlignSessionRequest> AlignParamsFromJson(const std::string& json, std::int64_t job_id);

/// The message of a failed job is stored as Status::ToString() ("CODE: text"); this
/// returns the gRPC code number of that prefix (0 when there is none).
int ErrorCodeOfMessage(const std::string& message);
v1::Job ToProto(const JobRecord& job);

/// TUM text ("t tx ty tz qx qy qz qw", t in seconds with 9 decimals, exact).
std::string ToTumText(const Trajectory& trajectory);

}  // namespace vlma::server
