// Archive: per-session alignments (store / replace / load) and the keyframe position query.

#include <algorithm>
#include <cmath>
#include <set>
#include <utility>

#include "storage/archive.h"
#include "storage/archive_impl.h"
#include "storage/blobs.h"
#include "storage/schema.h"

namespace vlma {

using storage_internal::CheckFinite;
using storage_internal::CheckPose;
using storage_internal::Database;
using storage_internal::NowNs;
using storage_internal::SessionAsset;
using storage_internal::Statement;
using storage_internal::Transaction;

namespace {

// ---------------------------------------------------------------- validation

Status ValidateMatch(const StoredMatch& m, const std::string& field) {
  const MatchCandidate& c = m.candidate;
  const std::pair<double, const char*> values[] = {
      {c.bow_score, "bow_score"},     {c.inlier_ratio, "inlier_ratio"}, {c.sc_distance, "sc_distance"},
      {c.sc_yaw_deg, "sc_yaw_deg"},   {c.fitness_mean, "fitness_mean"}, {c.fitness_inlier_ratio, "fitness_inlier_ratio"},
      {c.guess_correction_m, "guess_correction_m"},
  };
  for (const auto& [v, name] : values) VLMA_RETURN_IF_ERROR(CheckFinite(v, field + "." + name));
  VLMA_RETURN_IF_ERROR(CheckPose(c.T_frame_target, field + ".T_frame_target"));
  return CheckPose(c.T_ref_target, field + ".T_ref_target");
}

Status ValidateQuality(const AlignmentQuality& q) {
  VLMA_RETURN_IF_ERROR(CheckFinite(q.spline_rmse_m, "AlignmentRecord.quality.spline_rmse_m"));
  VLMA_RETURN_IF_ERROR(CheckFinite(q.total_ms, "AlignmentRecord.quality.total_ms"));
  for (const auto& [key, value] : q.figures) {
    if (key.empty()) return InvalidArgument("AlignmentRecord.quality.figures has an empty key");
    VLMA_RETURN_IF_ERROR(CheckFinite(value, "AlignmentRecord.quality.figures['" + key + "']"));
  }
  return Status::Ok();
}

Status ValidateKeyframePoses(const AlignmentRecord& a) {
  const bool placed = a.state == AlignmentState::kAligned || a.state == AlignmentState::kRoot;
  if (!placed && !a.keyframe_poses.empty()) {
    return InvalidArgument(std::string("AlignmentRecord.keyframe_poses must be empty for state ") +
                           AlignmentStateName(a.state));
  }
  std::set<std::int64_t> seen;
  for (size_t i = 0; i < a.keyframe_poses.size(); ++i) {
    const std::string field = "AlignmentRecord.keyframe_poses[" + std::to_string(i) + "]";
    VLMA_RETURN_IF_ERROR(CheckPose(a.keyframe_poses[i].T_asset_lidar, field + ".T_asset_lidar"));
    if (!seen.insert(a.keyframe_poses[i].keyframe_index).second) {
      return InvalidArgument(field + ".keyframe_index " + std::to_string(a.keyframe_poses[i].keyframe_index) +
                             " is repeated");
    }
  }
  return Status::Ok();
}

Status ValidateAlignment(const AlignmentRecord& a) {
  if (a.state == AlignmentState::kPending) return InvalidArgument("AlignmentRecord.state must not be pending");
  if (a.state == AlignmentState::kAligned && a.T_asset_session.control_poses.empty()) {
    return InvalidArgument("AlignmentRecord.T_asset_session has no control poses (required when aligned)");
  }
  if (!a.T_asset_session.control_poses.empty() || !a.T_asset_session.knot_times.empty()) {
    VLMA_RETURN_IF_ERROR(SE3Spline::FromParameters(a.T_asset_session).status().WithContext("AlignmentRecord.T_asset_session"));
  }
  VLMA_RETURN_IF_ERROR(a.T_asset_session_samples.Validate().WithContext("AlignmentRecord.T_asset_session_samples"));
  if (!a.support.empty() && a.support.size() != a.T_asset_session_samples.size()) {
    return InvalidArgument("AlignmentRecord.support has " + std::to_string(a.support.size()) + " entries for " +
                           std::to_string(a.T_asset_session_samples.size()) + " samples (one each, or none)");
  }
  for (size_t i = 0; i < a.support.size(); ++i) {
    if (std::isnan(a.support[i].gap_s) || a.support[i].gap_s < 0) {
      return InvalidArgument("AlignmentRecord.support[" + std::to_string(i) + "].gap_s must be >= 0");
    }
  }
  if (!a.covariance.empty() && a.covariance.size() != a.T_asset_session_samples.size()) {
    return InvalidArgument("AlignmentRecord.covariance has " + std::to_string(a.covariance.size()) + " entries for " +
                           std::to_string(a.T_asset_session_samples.size()) + " samples (one each, or none)");
  }
  for (size_t i = 0; i < a.covariance.size(); ++i) {
    const auto& c = a.covariance[i];
    if (!c.allFinite() || (c.diagonal().array() < 0).any() || !c.isApprox(c.transpose(), 1e-9)) {
      return InvalidArgument("AlignmentRecord.covariance[" + std::to_string(i) +
                             "] must be finite and symmetric with a non-negative diagonal");
    }
  }
  for (size_t i = 0; i < a.relative.size(); ++i) {
    const std::string field = "AlignmentRecord.relative[" + std::to_string(i) + "]";
    if (a.relative[i].reference_session_id <= 0) return InvalidArgument(field + ".reference_session_id must be > 0");
    VLMA_RETURN_IF_ERROR(a.relative[i].T_reference_session.Validate().WithContext(field + ".T_reference_session"));
  }
  for (size_t i = 0; i < a.matches.size(); ++i) {
    VLMA_RETURN_IF_ERROR(ValidateMatch(a.matches[i], "AlignmentRecord.matches[" + std::to_string(i) + "]"));
  }
  VLMA_RETURN_IF_ERROR(ValidateQuality(a.quality));
  return ValidateKeyframePoses(a);
}

// ---------------------------------------------------------------- write steps

/// The root rules of StoreAlignment; sets the asset frame when a root is stored for an
/// asset without one.
Status ApplyRootRules(Database& db, std::int64_t session_id, AlignmentState state) {
  VLMA_ASSIGN_OR_RETURN(const std::int64_t asset_id, SessionAsset(db, session_id));
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("SELECT frame_session_id FROM assets WHERE id = ?"));
  stmt.Bind(1, asset_id);
  VLMA_RETURN_IF_ERROR(stmt.Step().status());
  const std::int64_t frame = stmt.Int(0);
  const std::string sid = std::to_string(session_id);
  if (state == AlignmentState::kRoot && frame != 0 && frame != session_id) {
    return FailedPrecondition("session " + sid + " cannot be root: asset " + std::to_string(asset_id) +
                              " has its frame defined by session " + std::to_string(frame));
  }
  if (state != AlignmentState::kRoot && frame == session_id) {
    return FailedPrecondition("session " + sid + " defines the asset frame; its alignment state must stay root");
  }
  if (state == AlignmentState::kRoot && frame == 0) {
    VLMA_ASSIGN_OR_RETURN(Statement update, db.Prepare("UPDATE assets SET frame_session_id = ? WHERE id = ?"));
    VLMA_RETURN_IF_ERROR(update.Bind(1, session_id).Bind(2, asset_id).Run());
  }
  return Status::Ok();
}

Status ClearAlignment(Database& db, std::int64_t session_id) {
  VLMA_ASSIGN_OR_RETURN(Statement del, db.Prepare("DELETE FROM alignments WHERE session_id = ?"));
  VLMA_RETURN_IF_ERROR(del.Bind(1, session_id).Run());  // children cascade
  VLMA_ASSIGN_OR_RETURN(
      Statement clear,
      db.Prepare("UPDATE keyframes SET asset_pose = NULL, ax = NULL, ay = NULL, az = NULL WHERE session_id = ?"));
  return clear.Bind(1, session_id).Run();
}

Status InsertAlignmentRow(Archive::Impl& impl, std::int64_t session_id, const AlignmentRecord& a) {
  VLMA_RETURN_IF_ERROR(impl.CountRow());
  const bool with_support = impl.schema_version >= storage_internal::kPoseSupportSchemaVersion;
  const bool with_covariance = impl.schema_version >= storage_internal::kPoseCovarianceSchemaVersion;
  VLMA_ASSIGN_OR_RETURN(
      Statement stmt,
      impl.db->Prepare(std::string("INSERT INTO alignments (session_id, state, message, method, spline, samples, "
                                   "num_relative_poses, spline_rmse_m, spline_iterations, total_ms, created_at, job_id") +
                       (with_covariance ? ", support, covariance) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)"
                        : with_support  ? ", support) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)"
                                        : ") VALUES (?,?,?,?,?,?,?,?,?,?,?,?)")));
  stmt.Bind(1, session_id).Bind(2, static_cast<int>(a.state)).Bind(3, a.message).Bind(4, a.method);
  stmt.BindBlob(5, EncodeSplineParameters(a.T_asset_session)).BindBlob(6, EncodeTrajectory(a.T_asset_session_samples));
  stmt.Bind(7, a.quality.num_relative_poses).Bind(8, a.quality.spline_rmse_m).Bind(9, a.quality.spline_iterations);
  stmt.Bind(10, a.quality.total_ms).Bind(11, NowNs()).Bind(12, a.job_id);
  if (with_support && a.support.empty()) stmt.BindNull(13);
  else if (with_support) stmt.BindBlob(13, EncodePoseSupport(a.support));
  if (with_covariance && a.covariance.empty()) stmt.BindNull(14);
  else if (with_covariance) stmt.BindBlob(14, EncodePoseCovariances(a.covariance));
  return stmt.Run();
}

Status InsertRelative(Archive::Impl& impl, std::int64_t session_id, const AlignmentRecord& a) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl.db->Prepare("INSERT INTO alignment_relative "
                                                         "(session_id, row, reference_session_id, trajectory) "
                                                         "VALUES (?,?,?,?)"));
  for (size_t i = 0; i < a.relative.size(); ++i) {
    VLMA_RETURN_IF_ERROR(impl.CountRow());
    stmt.Bind(1, session_id).Bind(2, static_cast<std::int64_t>(i)).Bind(3, a.relative[i].reference_session_id);
    VLMA_RETURN_IF_ERROR(stmt.BindBlob(4, EncodeTrajectory(a.relative[i].T_reference_session)).Run());
  }
  return Status::Ok();
}

constexpr const char* kMatchColumns =
    "reference_session_id, target_time, reference_time, bow_score, lidar_retrieved, verify_run, verified, "
    "matches, inliers, inlier_ratio, lpr_run, sc_distance, sc_yaw_deg, lpr_pass, registered, T_ref_target, "
    "gicp_iterations, fitness_mean, fitness_inlier_ratio, fitness_pass, best_for_target, filter_inlier, verdict, "
    "T_frame_target, reference_index, reference_id, depth_votes, depth_agreeing, depth_guess, guess_correction_m";

Status InsertMatches(Archive::Impl& impl, std::int64_t session_id, const AlignmentRecord& a) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        impl.db->Prepare(std::string("INSERT INTO alignment_matches (session_id, row, ") +
                                         kMatchColumns + ") VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)"));
  for (size_t i = 0; i < a.matches.size(); ++i) {
    VLMA_RETURN_IF_ERROR(impl.CountRow());
    const MatchCandidate& c = a.matches[i].candidate;
    stmt.Bind(1, session_id).Bind(2, static_cast<std::int64_t>(i)).Bind(3, a.matches[i].reference_session_id);
    stmt.Bind(4, c.target_time).Bind(5, c.reference_time).Bind(6, c.bow_score).Bind(7, c.lidar_retrieved);
    stmt.Bind(8, c.verify_run).Bind(9, c.verified).Bind(10, static_cast<std::int64_t>(c.matches));
    stmt.Bind(11, static_cast<std::int64_t>(c.inliers)).Bind(12, c.inlier_ratio).Bind(13, c.lpr_run);
    stmt.Bind(14, c.sc_distance).Bind(15, c.sc_yaw_deg).Bind(16, c.lpr_pass).Bind(17, c.registered);
    stmt.BindBlob(18, EncodePose(c.T_ref_target)).Bind(19, c.gicp_iterations).Bind(20, c.fitness_mean);
    stmt.Bind(21, c.fitness_inlier_ratio).Bind(22, c.fitness_pass).Bind(23, c.best_for_target);
    stmt.Bind(24, c.filter_inlier).Bind(25, c.verdict).BindBlob(26, EncodePose(c.T_frame_target));
    stmt.Bind(27, static_cast<std::int64_t>(c.reference)).Bind(28, c.reference_id);
    stmt.Bind(29, static_cast<std::int64_t>(c.depth_votes)).Bind(30, static_cast<std::int64_t>(c.depth_agreeing));
    stmt.Bind(31, c.depth_guess).Bind(32, c.guess_correction_m);
    VLMA_RETURN_IF_ERROR(stmt.Run());
  }
  return Status::Ok();
}

Status InsertFigures(Archive::Impl& impl, std::int64_t session_id, const AlignmentQuality& q) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        impl.db->Prepare("INSERT INTO alignment_figures (session_id, key, value) VALUES (?,?,?)"));
  for (const auto& [key, value] : q.figures) {
    VLMA_RETURN_IF_ERROR(impl.CountRow());
    VLMA_RETURN_IF_ERROR(stmt.Bind(1, session_id).Bind(2, key).Bind(3, value).Run());
  }
  return Status::Ok();
}

Status SetKeyframePoses(Archive::Impl& impl, std::int64_t session_id, const AlignmentRecord& a) {
  Database& db = *impl.db;
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("UPDATE keyframes SET asset_pose = ?, ax = ?, ay = ?, az = ? "
                                                   "WHERE session_id = ? AND idx = ?"));
  for (const KeyframeAssetPose& k : a.keyframe_poses) {
    VLMA_RETURN_IF_ERROR(impl.CountRow());
    const Eigen::Vector3d t = k.T_asset_lidar.translation();
    stmt.BindBlob(1, EncodePose(k.T_asset_lidar)).Bind(2, t.x()).Bind(3, t.y()).Bind(4, t.z());
    VLMA_RETURN_IF_ERROR(stmt.Bind(5, session_id).Bind(6, k.keyframe_index).Run());
    if (db.Changes() != 1) {
      return NotFound("session " + std::to_string(session_id) + " has no keyframe " + std::to_string(k.keyframe_index) +
                      " (AlignmentRecord.keyframe_poses)");
    }
  }
  return Status::Ok();
}

Status SetSessionState(Database& db, std::int64_t session_id, const AlignmentRecord& a) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare("UPDATE sessions SET alignment_state = ?, alignment_message = ? WHERE id = ?"));
  return stmt.Bind(1, static_cast<int>(a.state)).Bind(2, a.message).Bind(3, session_id).Run();
}

// ---------------------------------------------------------------- read steps

Result<MatchCandidate> ReadMatch(const Statement& s) {
  MatchCandidate c;
  c.target_time = s.Int(1);
  c.reference_time = s.Int(2);
  c.bow_score = s.Double(3);
  c.lidar_retrieved = s.Int(4) != 0;
  c.verify_run = s.Int(5) != 0;
  c.verified = s.Int(6) != 0;
  c.matches = static_cast<size_t>(s.Int(7));
  c.inliers = static_cast<size_t>(s.Int(8));
  c.inlier_ratio = s.Double(9);
  c.lpr_run = s.Int(10) != 0;
  c.sc_distance = s.Double(11);
  c.sc_yaw_deg = s.Double(12);
  c.lpr_pass = s.Int(13) != 0;
  c.registered = s.Int(14) != 0;
  VLMA_ASSIGN_OR_RETURN(c.T_ref_target, DecodePose(s.BlobView(15)));
  c.gicp_iterations = static_cast<int>(s.Int(16));
  c.fitness_mean = s.Double(17);
  c.fitness_inlier_ratio = s.Double(18);
  c.fitness_pass = s.Int(19) != 0;
  c.best_for_target = s.Int(20) != 0;
  c.filter_inlier = s.Int(21) != 0;
  c.verdict = s.Text(22);
  VLMA_ASSIGN_OR_RETURN(c.T_frame_target, DecodePose(s.BlobView(23)));
  c.reference = static_cast<size_t>(s.Int(24));
  c.reference_id = s.Int(25);
  c.depth_votes = static_cast<size_t>(s.Int(26));
  c.depth_agreeing = static_cast<size_t>(s.Int(27));
  c.depth_guess = s.Int(28) != 0;
  c.guess_correction_m = s.Double(29);
  return c;
}

/// Fills everything but the alignments row itself.
Status ReadAlignmentChildren(Database& db, std::int64_t session_id, AlignmentRecord& a) {
  VLMA_ASSIGN_OR_RETURN(Statement rel, db.Prepare("SELECT reference_session_id, trajectory FROM alignment_relative "
                                                   "WHERE session_id = ? ORDER BY row"));
  rel.Bind(1, session_id);
  while (true) {
    VLMA_ASSIGN_OR_RETURN(const bool row, rel.Step());
    if (!row) break;
    RelativeTrajectory r;
    r.reference_session_id = rel.Int(0);
    VLMA_ASSIGN_OR_RETURN(r.T_reference_session, DecodeTrajectory(rel.BlobView(1)));
    a.relative.push_back(std::move(r));
  }
  VLMA_ASSIGN_OR_RETURN(Statement matches, db.Prepare(std::string("SELECT ") + kMatchColumns +
                                                      " FROM alignment_matches WHERE session_id = ? ORDER BY row"));
  matches.Bind(1, session_id);
  while (true) {
    VLMA_ASSIGN_OR_RETURN(const bool row, matches.Step());
    if (!row) break;
    StoredMatch m;
    m.reference_session_id = matches.Int(0);
    VLMA_ASSIGN_OR_RETURN(m.candidate, ReadMatch(matches));
    a.matches.push_back(std::move(m));
  }
  VLMA_ASSIGN_OR_RETURN(Statement figures, db.Prepare("SELECT key, value FROM alignment_figures WHERE session_id = ?"));
  figures.Bind(1, session_id);
  while (true) {
    VLMA_ASSIGN_OR_RETURN(const bool row, figures.Step());
    if (!row) break;
    a.quality.figures.emplace(figures.Text(0), figures.Double(1));
  }
  VLMA_ASSIGN_OR_RETURN(Statement poses, db.Prepare("SELECT idx, asset_pose FROM keyframes WHERE session_id = ? "
                                                    "AND asset_pose IS NOT NULL ORDER BY idx"));
  poses.Bind(1, session_id);
  while (true) {
    VLMA_ASSIGN_OR_RETURN(const bool row, poses.Step());
    if (!row) break;
    KeyframeAssetPose k;
    k.keyframe_index = poses.Int(0);
    VLMA_ASSIGN_OR_RETURN(k.T_asset_lidar, DecodePose(poses.BlobView(1)));
    a.keyframe_poses.push_back(k);
  }
  return Status::Ok();
}

}  // namespace

namespace {

/// Every reference session of the relative trajectories and matches must exist now (the
/// foreign keys would refuse the rows anyway; this names the session): a reference
/// deleted while the alignment ran makes the result FAILED_PRECONDITION, not stored.
Status CheckReferences(Database& db, std::int64_t session_id, const AlignmentRecord& a) {
  std::set<std::int64_t> ids;
  for (const RelativeTrajectory& r : a.relative) ids.insert(r.reference_session_id);
  for (const StoredMatch& m : a.matches) ids.insert(m.reference_session_id);
  for (const std::int64_t id : ids) {
    const Result<std::int64_t> asset = SessionAsset(db, id);
    if (asset.status().code() == StatusCode::kNotFound) {
      return FailedPrecondition("reference session " + std::to_string(id) + " of session " +
                                std::to_string(session_id) + " was deleted; the alignment is not stored");
    }
    VLMA_RETURN_IF_ERROR(asset.status());
  }
  return Status::Ok();
}

}  // namespace

Status Archive::StoreAlignment(std::int64_t session_id, const AlignmentRecord& alignment) {
  VLMA_RETURN_IF_ERROR(ValidateAlignment(alignment));
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  impl_->rows_written = 0;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_RETURN_IF_ERROR(ApplyRootRules(db, session_id, alignment.state));
  VLMA_RETURN_IF_ERROR(CheckReferences(db, session_id, alignment));
  VLMA_RETURN_IF_ERROR(ClearAlignment(db, session_id));
  VLMA_RETURN_IF_ERROR(InsertAlignmentRow(*impl_, session_id, alignment));
  VLMA_RETURN_IF_ERROR(InsertRelative(*impl_, session_id, alignment));
  VLMA_RETURN_IF_ERROR(InsertMatches(*impl_, session_id, alignment));
  VLMA_RETURN_IF_ERROR(InsertFigures(*impl_, session_id, alignment.quality));
  if (impl_->schema_version >= storage_internal::kChangesSchemaVersion) {
    // Its change reports (as target or reference) compared the old placement: stale now.
    VLMA_ASSIGN_OR_RETURN(Statement stale, db.Prepare("DELETE FROM change_reports WHERE session_id = ?1 OR "
                                                      "reference_session_id = ?1"));
    VLMA_RETURN_IF_ERROR(stale.Bind(1, session_id).Run());
  }
  VLMA_RETURN_IF_ERROR(SetKeyframePoses(*impl_, session_id, alignment));
  VLMA_RETURN_IF_ERROR(SetSessionState(db, session_id, alignment));
  return tx.Commit();
}

Result<AlignmentRecord> Archive::LoadAlignment(std::int64_t session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(SessionAsset(db, session_id).status());
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare(std::string("SELECT state, message, method, spline, samples, num_relative_poses, "
                                               "spline_rmse_m, spline_iterations, total_ms, created_at, job_id, ") +
                                   (impl_->schema_version >= storage_internal::kPoseSupportSchemaVersion ? "support" : "NULL") +
                                   (impl_->schema_version >= storage_internal::kPoseCovarianceSchemaVersion ? ", covariance" : ", NULL") +
                                   " FROM alignments WHERE session_id = ?"));
  stmt.Bind(1, session_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  const std::string context = "alignment of session " + std::to_string(session_id);
  if (!row) return NotFound("session " + std::to_string(session_id) + " has no stored alignment");
  AlignmentRecord a;
  const std::int64_t state = stmt.Int(0);
  if (state <= 0 || state > static_cast<std::int64_t>(AlignmentState::kFailed)) {
    return DataLoss(context + ": unknown state " + std::to_string(state));
  }
  a.state = static_cast<AlignmentState>(state);
  a.message = stmt.Text(1);
  a.method = stmt.Text(2);
  Result<SE3SplineParameters> spline = DecodeSplineParameters(stmt.BlobView(3));
  if (!spline.ok()) return spline.status().WithContext(context);
  a.T_asset_session = std::move(spline).value();
  Result<Trajectory> samples = DecodeTrajectory(stmt.BlobView(4));
  if (!samples.ok()) return samples.status().WithContext(context);
  a.T_asset_session_samples = std::move(samples).value();
  a.quality.num_relative_poses = static_cast<int>(stmt.Int(5));
  a.quality.spline_rmse_m = stmt.Double(6);
  a.quality.spline_iterations = static_cast<int>(stmt.Int(7));
  a.quality.total_ms = stmt.Double(8);
  a.created_at = stmt.Int(9);
  a.job_id = stmt.Int(10);
  if (!stmt.IsNull(11)) {
    Result<std::vector<PoseSupport>> support = DecodePoseSupport(stmt.BlobView(11));
    if (!support.ok()) return support.status().WithContext(context);
    if (support->size() != a.T_asset_session_samples.size()) {
      return DataLoss(context + ": " + std::to_string(support->size()) + " support entries for " +
                      std::to_string(a.T_asset_session_samples.size()) + " samples");
    }
    a.support = std::move(support).value();
  }
  if (!stmt.IsNull(12)) {
    Result<std::vector<Eigen::Matrix<double, 6, 6>>> covariance = DecodePoseCovariances(stmt.BlobView(12));
    if (!covariance.ok()) return covariance.status().WithContext(context);
    if (covariance->size() != a.T_asset_session_samples.size()) {
      return DataLoss(context + ": " + std::to_string(covariance->size()) + " covariances for " +
                      std::to_string(a.T_asset_session_samples.size()) + " samples");
    }
    a.covariance = std::move(covariance).value();
  }
  VLMA_RETURN_IF_ERROR(ReadAlignmentChildren(db, session_id, a).WithContext(context));
  return a;
}

Result<std::vector<NearbyKeyframe>> Archive::KeyframesNear(std::int64_t asset_id, const Eigen::Vector3d& p_asset,
                                                           double radius_m) {
  if (!p_asset.allFinite()) return InvalidArgument("KeyframesNear: p_asset must be finite");
  if (!(radius_m > 0.0) || !std::isfinite(radius_m)) {
    return InvalidArgument("KeyframesNear: radius_m must be finite and > 0, got " + std::to_string(radius_m));
  }
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(storage_internal::RequireAsset(db, asset_id));
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare("SELECT k.session_id, k.idx, k.stamp, k.asset_pose FROM keyframes k "
                                   "JOIN sessions s ON s.id = k.session_id WHERE s.asset_id = ? "
                                   "AND k.ax BETWEEN ? AND ? AND k.ay BETWEEN ? AND ? AND k.az BETWEEN ? AND ?"));
  stmt.Bind(1, asset_id);
  for (int axis = 0; axis < 3; ++axis) {
    stmt.Bind(2 + 2 * axis, p_asset[axis] - radius_m).Bind(3 + 2 * axis, p_asset[axis] + radius_m);
  }
  std::vector<NearbyKeyframe> out;
  while (true) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) break;
    NearbyKeyframe k;
    k.session_id = stmt.Int(0);
    k.keyframe_index = stmt.Int(1);
    k.stamp = stmt.Int(2);
    Result<Pose> pose = DecodePose(stmt.BlobView(3));
    if (!pose.ok()) {
      return pose.status().WithContext("session " + std::to_string(k.session_id) + " keyframe " +
                                       std::to_string(k.keyframe_index));
    }
    k.T_asset_lidar = *pose;
    k.distance_m = (k.T_asset_lidar.translation() - p_asset).norm();
    if (k.distance_m <= radius_m) out.push_back(k);
  }
  std::sort(out.begin(), out.end(), [](const NearbyKeyframe& a, const NearbyKeyframe& b) {
    if (a.distance_m != b.distance_m) return a.distance_m < b.distance_m;
    return std::pair(a.session_id, a.keyframe_index) < std::pair(b.session_id, b.keyframe_index);
  });
  return out;
}

}  // namespace vlma
