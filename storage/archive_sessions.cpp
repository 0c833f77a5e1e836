// Archive: sessions (validation, insert, list, delete) and the loads of their parts
// (trajectory, calibration, keyframes, scans).

#include <algorithm>
#include <cmath>
#include <utility>

#include "core/se3.h"
#include "storage/archive.h"
#include "storage/archive_impl.h"
#include "storage/blobs.h"
#include "storage/scan_codec.h"
#include "storage/schema.h"

namespace vlma {

using storage_internal::AssetState;
using storage_internal::CheckPose;
using storage_internal::Database;
using storage_internal::NowNs;
using storage_internal::ReadAssetState;
using storage_internal::RequireAsset;
using storage_internal::SessionAsset;
using storage_internal::Statement;
using storage_internal::Transaction;
using storage_internal::VocabularyFingerprint;

namespace {

// ---------------------------------------------------------------- NewSession validation

Status ValidateBow(const BowVector& bow, const std::string& field) {
  for (size_t i = 0; i < bow.size(); ++i) {
    if (!std::isfinite(bow[i].second)) return InvalidArgument(field + "[" + std::to_string(i) + "] weight is not finite");
    if (i > 0 && bow[i].first <= bow[i - 1].first) {
      return InvalidArgument(field + " words must be sorted and unique (entry " + std::to_string(i) + ")");
    }
  }
  return Status::Ok();
}

Status ValidateKeyframe(const KeyframeRecord& k, const std::string& field) {
  VLMA_RETURN_IF_ERROR(CheckPose(k.T_world_lidar, field + ".T_world_lidar"));
  VLMA_RETURN_IF_ERROR(k.features.Validate().WithContext(field + ".features"));
  VLMA_RETURN_IF_ERROR(ValidateBow(k.bow, field + ".bow"));
  if (k.scancontext) {
    if (k.scancontext->empty()) return InvalidArgument(field + ".scancontext is empty");
    if (!k.scancontext->matrix.allFinite()) return InvalidArgument(field + ".scancontext matrix is not finite");
  }
  if (k.scancontext_ring_key != ScanContextRingKey::kMean && k.scancontext_ring_key != ScanContextRingKey::kOccupancy) {
    return InvalidArgument(field + ".scancontext_ring_key is not a ScanContextRingKey");
  }
  return Status::Ok();
}

Status ValidateNewSession(const NewSession& s) {
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(s.name, "NewSession.name"));
  if (s.trajectory.empty()) return InvalidArgument("NewSession.trajectory is empty");
  VLMA_RETURN_IF_ERROR(s.trajectory.Validate().WithContext("NewSession.trajectory"));
  if (s.calibration) VLMA_RETURN_IF_ERROR(s.calibration->Validate().WithContext("NewSession.calibration"));
  for (const auto& [key, value] : s.metadata.extra) {
    if (key.empty()) return InvalidArgument("NewSession.metadata.extra has an empty key");
  }
  for (size_t i = 0; i < s.keyframes.size(); ++i) {
    const std::string field = "NewSession.keyframes[" + std::to_string(i) + "]";
    VLMA_RETURN_IF_ERROR(ValidateKeyframe(s.keyframes[i], field));
    if (i > 0 && s.keyframes[i].stamp < s.keyframes[i - 1].stamp) {
      return InvalidArgument(field + ".stamp " + std::to_string(s.keyframes[i].stamp) + " is before the previous keyframe's");
    }
  }
  for (size_t i = 0; i < s.scans.size(); ++i) {
    const std::string field = "NewSession.scans[" + std::to_string(i) + "]";
    if (i > 0 && s.scans[i].stamp <= s.scans[i - 1].stamp) {
      return InvalidArgument(field + ".stamp " + std::to_string(s.scans[i].stamp) + " does not increase");
    }
    Result<ScanBlobInfo> info = InspectScan(s.scans[i].data);
    if (!info.ok()) return InvalidArgument(field + ".data: " + info.status().message());
  }
  return Status::Ok();
}

constexpr const char* kSessionColumns =
    "SELECT id, asset_id, name, meta_asset, capture_date, camera, lidar, created_at, calibration IS NOT NULL, "
    "begin_time, end_time, num_poses, num_keyframes, num_reference_keyframes, num_scans, bytes, "
    "alignment_state, alignment_message FROM sessions ";

Result<SessionRecord> ReadSession(const Statement& stmt) {
  SessionRecord s;
  s.id = stmt.Int(0);
  s.asset_id = stmt.Int(1);
  s.name = stmt.Text(2);
  s.metadata.asset = stmt.Text(3);
  s.metadata.capture_date = stmt.Text(4);
  s.metadata.camera = stmt.Text(5);
  s.metadata.lidar = stmt.Text(6);
  s.created_at = stmt.Int(7);
  s.has_calibration = stmt.Int(8) != 0;
  s.begin_time = stmt.Int(9);
  s.end_time = stmt.Int(10);
  s.num_poses = static_cast<size_t>(stmt.Int(11));
  s.num_keyframes = static_cast<size_t>(stmt.Int(12));
  s.num_reference_keyframes = static_cast<size_t>(stmt.Int(13));
  s.num_scans = static_cast<size_t>(stmt.Int(14));
  s.bytes = stmt.Int(15);
  const std::int64_t state = stmt.Int(16);
  if (state < 0 || state > static_cast<std::int64_t>(AlignmentState::kFailed)) {
    return DataLoss("session " + std::to_string(s.id) + ": unknown alignment state " + std::to_string(state));
  }
  s.alignment_state = static_cast<AlignmentState>(state);
  s.alignment_message = stmt.Text(17);
  return s;
}

Status ReadSessionExtra(Database& db, SessionRecord& s) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("SELECT key, value FROM session_extra WHERE session_id = ?"));
  stmt.Bind(1, s.id);
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return Status::Ok();
    s.metadata.extra.emplace(stmt.Text(0), stmt.Text(1));
  }
}

/// Sessions matching `where` (with one int64 parameter), extras included.
Result<std::vector<SessionRecord>> QuerySessions(Database& db, const std::string& where, std::int64_t param) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(std::string(kSessionColumns) + where));
  stmt.Bind(1, param);
  std::vector<SessionRecord> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) break;
    VLMA_ASSIGN_OR_RETURN(SessionRecord s, ReadSession(stmt));
    out.push_back(std::move(s));
  }
  for (SessionRecord& s : out) VLMA_RETURN_IF_ERROR(ReadSessionExtra(db, s));
  return out;
}

Status WithSession(std::int64_t session_id, const Status& s) {
  return s.ok() ? s : s.WithContext("session " + std::to_string(session_id));
}

/// Decodes one keyframe row of LoadKeyframes' query.
Result<KeyframeRecord> ReadKeyframe(const Statement& stmt) {
  KeyframeRecord k;
  k.index = stmt.Int(0);
  k.stamp = stmt.Int(1);
  const std::string field = "keyframe " + std::to_string(k.index);
  Result<Pose> pose = DecodePose(stmt.BlobView(2));
  if (!pose.ok()) return pose.status().WithContext(field);
  k.T_world_lidar = *pose;
  k.reference = stmt.Int(3) != 0;
  if (!stmt.IsNull(4)) {
    Result<Features> f = DecodeFeatures(stmt.BlobView(4));
    if (!f.ok()) return f.status().WithContext(field);
    k.features = std::move(f).value();
  }
  if (!stmt.IsNull(5)) {
    Result<BowVector> bow = DecodeBow(stmt.BlobView(5));
    if (!bow.ok()) return bow.status().WithContext(field);
    k.bow = std::move(bow).value();
  }
  if (!stmt.IsNull(6)) {
    k.scancontext_ring_key = stmt.Int(8) == 1 ? ScanContextRingKey::kOccupancy : ScanContextRingKey::kMean;
    if (!stmt.IsNull(9)) {
      Result<Eigen::MatrixXf> m = DecodeMatrix(stmt.BlobView(9), stmt.Int(6), stmt.Int(7));
      if (!m.ok()) return m.status().WithContext(field + " ScanContext");
      k.scancontext = ScanContextFromMatrix(std::move(m).value(), k.scancontext_ring_key);
    }
  }
  if (!stmt.IsNull(10)) k.thumbnail_jpeg = stmt.Blob(10);
  if (!stmt.IsNull(11)) {
    Result<Pose> asset_pose = DecodePose(stmt.BlobView(11));
    if (!asset_pose.ok()) return asset_pose.status().WithContext(field + " T_asset_lidar");
    k.T_asset_lidar = *asset_pose;
  }
  return k;
}

// ---------------------------------------------------------------- InsertSession steps

Result<std::int64_t> InsertSessionRow(Database& db, std::int64_t asset_id, const NewSession& s,
                                      const Blob& trajectory, const Blob* calibration) {
  VLMA_ASSIGN_OR_RETURN(
      Statement stmt,
      db.Prepare("INSERT INTO sessions (asset_id, name, meta_asset, capture_date, camera, lidar, created_at, "
                 "calibration, trajectory, begin_time, end_time, num_poses, num_keyframes, num_reference_keyframes, "
                 "num_scans, bytes, alignment_state) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,0,?)"));
  const auto num_reference = std::count_if(s.keyframes.begin(), s.keyframes.end(),
                                           [](const KeyframeRecord& k) { return k.reference; });
  stmt.Bind(1, asset_id).Bind(2, s.name).Bind(3, s.metadata.asset).Bind(4, s.metadata.capture_date);
  stmt.Bind(5, s.metadata.camera).Bind(6, s.metadata.lidar).Bind(7, NowNs());
  if (calibration != nullptr) {
    stmt.BindBlob(8, *calibration);
  } else {
    stmt.BindNull(8);
  }
  stmt.BindBlob(9, trajectory).Bind(10, s.trajectory.begin_time()).Bind(11, s.trajectory.end_time());
  stmt.Bind(12, static_cast<std::int64_t>(s.trajectory.size()));
  stmt.Bind(13, static_cast<std::int64_t>(s.keyframes.size())).Bind(14, static_cast<std::int64_t>(num_reference));
  stmt.Bind(15, static_cast<std::int64_t>(s.scans.size()));
  stmt.Bind(16, static_cast<std::int64_t>(s.defines_asset_frame ? AlignmentState::kRoot : AlignmentState::kPending));
  Status st = stmt.Run();
  if (st.code() == StatusCode::kAlreadyExists) {
    return AlreadyExists("session '" + s.name + "' already exists in asset " + std::to_string(asset_id));
  }
  VLMA_RETURN_IF_ERROR(st);
  return db.LastInsertRowId();
}

Status InsertExtra(Database& db, std::int64_t session_id, const SessionMetadata& metadata) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare("INSERT INTO session_extra (session_id, key, value) VALUES (?,?,?)"));
  for (const auto& [key, value] : metadata.extra) {
    VLMA_RETURN_IF_ERROR(stmt.Bind(1, session_id).Bind(2, key).Bind(3, value).Run());
  }
  return Status::Ok();
}

/// Binds a blob, or NULL when `present` is false.
void BindOptionalBlob(Statement& stmt, int i, bool present, const Blob& blob) {
  if (present) {
    stmt.BindBlob(i, blob);
  } else {
    stmt.BindNull(i);
  }
}

/// Inserts every keyframe; adds their blob bytes to *bytes.
Status InsertKeyframes(Archive::Impl& impl, std::int64_t session_id, const NewSession& s, std::int64_t* bytes) {
  VLMA_ASSIGN_OR_RETURN(
      Statement stmt,
      impl.db->Prepare("INSERT INTO keyframes (session_id, idx, stamp, pose, reference, features, bow, sc_rows, "
                       "sc_cols, sc_ring_key, sc_matrix, thumbnail, asset_pose, ax, ay, az) "
                       "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)"));
  for (size_t i = 0; i < s.keyframes.size(); ++i) {
    const KeyframeRecord& k = s.keyframes[i];
    VLMA_RETURN_IF_ERROR(impl.CountRow());
    const Blob pose = EncodePose(k.T_world_lidar);
    const Blob features = k.features.empty() ? Blob{} : EncodeFeatures(k.features);
    const Blob bow = k.bow.empty() ? Blob{} : EncodeBow(k.bow);
    const Blob matrix = k.scancontext ? EncodeMatrix(k.scancontext->matrix) : Blob{};
    stmt.Bind(1, session_id).Bind(2, static_cast<std::int64_t>(i)).Bind(3, k.stamp).BindBlob(4, pose);
    stmt.Bind(5, k.reference);
    BindOptionalBlob(stmt, 6, !k.features.empty(), features);
    BindOptionalBlob(stmt, 7, !k.bow.empty(), bow);
    if (k.scancontext) {
      stmt.Bind(8, static_cast<std::int64_t>(k.scancontext->matrix.rows()));
      stmt.Bind(9, static_cast<std::int64_t>(k.scancontext->matrix.cols()));
      stmt.Bind(10, static_cast<int>(k.scancontext_ring_key)).BindBlob(11, matrix);
    } else {
      stmt.BindNull(8).BindNull(9).BindNull(10).BindNull(11);
    }
    BindOptionalBlob(stmt, 12, !k.thumbnail_jpeg.empty(), k.thumbnail_jpeg);
    if (s.defines_asset_frame) {  // the root's world frame is the asset frame
      const Eigen::Vector3d t = k.T_world_lidar.translation();
      stmt.BindBlob(13, pose).Bind(14, t.x()).Bind(15, t.y()).Bind(16, t.z());
    } else {
      stmt.BindNull(13).BindNull(14).BindNull(15).BindNull(16);
    }
    VLMA_RETURN_IF_ERROR(stmt.Run());
    *bytes += static_cast<std::int64_t>(pose.size() + features.size() + bow.size() + matrix.size() +
                                        k.thumbnail_jpeg.size() + (s.defines_asset_frame ? pose.size() : 0));
  }
  return Status::Ok();
}

Status InsertScans(Archive::Impl& impl, std::int64_t session_id, const NewSession& s, std::int64_t* bytes) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        impl.db->Prepare("INSERT INTO scans (session_id, idx, stamp, data) VALUES (?,?,?,?)"));
  for (size_t i = 0; i < s.scans.size(); ++i) {
    VLMA_RETURN_IF_ERROR(impl.CountRow());
    stmt.Bind(1, session_id).Bind(2, static_cast<std::int64_t>(i)).Bind(3, s.scans[i].stamp);
    VLMA_RETURN_IF_ERROR(stmt.BindBlob(4, s.scans[i].data).Run());
    *bytes += static_cast<std::int64_t>(s.scans[i].data.size());
  }
  return Status::Ok();
}

Status UpdateAssetForSession(Database& db, std::int64_t asset_id, std::int64_t session_id, const NewSession& s,
                             std::uint64_t vocabulary_fingerprint) {
  if (s.defines_asset_frame) {
    VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("UPDATE assets SET frame_session_id = ? WHERE id = ?"));
    VLMA_RETURN_IF_ERROR(stmt.Bind(1, session_id).Bind(2, asset_id).Run());
  }
  if (s.vocabulary) {
    VLMA_ASSIGN_OR_RETURN(Statement stmt,
                          db.Prepare("UPDATE assets SET vocabulary = ?, vocabulary_fingerprint = ? WHERE id = ?"));
    stmt.BindBlob(1, *s.vocabulary).Bind(2, static_cast<std::int64_t>(vocabulary_fingerprint)).Bind(3, asset_id);
    VLMA_RETURN_IF_ERROR(stmt.Run());
  }
  return Status::Ok();
}

}  // namespace

// ---------------------------------------------------------------- sessions

Result<std::int64_t> Archive::InsertSession(std::int64_t asset_id, const NewSession& session) {
  VLMA_RETURN_IF_ERROR(ValidateNewSession(session));
  std::uint64_t fingerprint = 0;
  if (session.vocabulary) {
    VLMA_ASSIGN_OR_RETURN(fingerprint, VocabularyFingerprint(*session.vocabulary, "NewSession.vocabulary"));
  }
  const Blob trajectory = EncodeTrajectory(session.trajectory);
  const Blob calibration = session.calibration ? EncodeCalibration(*session.calibration) : Blob{};

  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  impl_->rows_written = 0;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_ASSIGN_OR_RETURN(const AssetState asset, ReadAssetState(db, asset_id));
  if (session.defines_asset_frame && asset.frame_session_id != 0) {
    return FailedPrecondition("asset " + std::to_string(asset_id) + " already has its frame defined by session " +
                              std::to_string(asset.frame_session_id));
  }
  if (session.vocabulary && asset.has_vocabulary) {
    return FailedPrecondition("asset " + std::to_string(asset_id) + " already has a vocabulary (it is set once)");
  }
  VLMA_RETURN_IF_ERROR(impl_->CountRow());
  VLMA_ASSIGN_OR_RETURN(const std::int64_t id, InsertSessionRow(db, asset_id, session, trajectory,
                                                                session.calibration ? &calibration : nullptr));
  VLMA_RETURN_IF_ERROR(InsertExtra(db, id, session.metadata));
  std::int64_t bytes = static_cast<std::int64_t>(trajectory.size() + calibration.size());
  VLMA_RETURN_IF_ERROR(InsertKeyframes(*impl_, id, session, &bytes));
  VLMA_RETURN_IF_ERROR(InsertScans(*impl_, id, session, &bytes));
  VLMA_RETURN_IF_ERROR(UpdateAssetForSession(db, asset_id, id, session, fingerprint));
  VLMA_ASSIGN_OR_RETURN(Statement update, db.Prepare("UPDATE sessions SET bytes = ? WHERE id = ?"));
  VLMA_RETURN_IF_ERROR(update.Bind(1, bytes).Bind(2, id).Run());
  VLMA_RETURN_IF_ERROR(tx.Commit());
  return id;
}

Result<SessionRecord> Archive::GetSession(std::int64_t session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*impl_->db, Transaction::Kind::kRead));
  VLMA_ASSIGN_OR_RETURN(std::vector<SessionRecord> sessions, QuerySessions(*impl_->db, "WHERE id = ?", session_id));
  if (sessions.empty()) return NotFound("session " + std::to_string(session_id) + " not found");
  return std::move(sessions.front());
}

Result<std::vector<SessionRecord>> Archive::ListSessions(std::int64_t asset_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*impl_->db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(RequireAsset(*impl_->db, asset_id));
  return QuerySessions(*impl_->db, "WHERE asset_id = ? ORDER BY capture_date, created_at, id", asset_id);
}

namespace {

/// "a, b and c" of the rows `sql` returns (column 0 formatted by `item`), at most 10 named.
template <class F>
Result<std::string> NameRows(Database& db, const std::string& sql, std::int64_t p1, std::int64_t p2, F item) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(sql));
  stmt.Bind(1, p1).Bind(2, p2);
  std::vector<std::string> names;
  size_t total = 0;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) break;
    if (++total <= 10) names.push_back(item(stmt));
  }
  std::string out;
  for (size_t i = 0; i < names.size(); ++i) out += (i == 0 ? "" : i + 1 == names.size() && total == names.size() ? " and " : ", ") + names[i];
  if (total > names.size()) out += " and " + std::to_string(total - names.size()) + " more";
  return out;
}

std::string SessionItem(const Statement& s) { return "session " + std::to_string(s.Int(0)) + " ('" + s.Text(1) + "')"; }

}  // namespace

Status Archive::DeleteSession(std::int64_t session_id, bool cascade_references) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t asset_id, SessionAsset(db, session_id));
  VLMA_ASSIGN_OR_RETURN(Statement info, db.Prepare("SELECT s.name, s.alignment_state, a.name FROM sessions s "
                                                   "JOIN assets a ON a.id = s.asset_id WHERE s.id = ?"));
  info.Bind(1, session_id);
  VLMA_RETURN_IF_ERROR(info.Step().status());
  const std::string what = "session " + std::to_string(session_id) + " ('" + info.Text(0) + "')";
  const auto state = static_cast<AlignmentState>(info.Int(1));
  const std::string asset_name = info.Text(2);
  const auto queued = static_cast<std::int64_t>(JobState::kQueued);
  const auto running = static_cast<std::int64_t>(JobState::kRunning);
  const auto job_item = [](const Statement& j) {
    return "job " + std::to_string(j.Int(0)) + " (aligning session " + std::to_string(j.Int(1)) + ")";
  };
  VLMA_ASSIGN_OR_RETURN(const std::string own_jobs,
                        NameRows(db, "SELECT id, session_id FROM jobs WHERE session_id = ?1 AND state IN (?2, " +
                                         std::to_string(running) + ") ORDER BY id",
                                 session_id, queued, job_item));
  if (!own_jobs.empty()) {
    return FailedPrecondition(what + " has a queued or running alignment: " + own_jobs + "; cancel it first");
  }
  if (state == AlignmentState::kRoot || state == AlignmentState::kAligned) {
    VLMA_ASSIGN_OR_RETURN(
        const std::string asset_jobs,
        NameRows(db, "SELECT j.id, j.session_id FROM jobs j JOIN sessions s ON s.id = j.session_id "
                     "WHERE s.asset_id = ?1 AND j.state IN (?2, " + std::to_string(running) + ") ORDER BY j.id",
                 asset_id, queued, job_item));
    if (!asset_jobs.empty()) {
      return FailedPrecondition(what + " has a place in asset '" + asset_name + "' and " + asset_jobs +
                                " may use it as a reference; wait for it or cancel it first");
    }
  }
  VLMA_ASSIGN_OR_RETURN(const AssetState asset, ReadAssetState(db, asset_id));
  if (asset.frame_session_id == session_id) {
    VLMA_ASSIGN_OR_RETURN(const std::string aligned,
                          NameRows(db, "SELECT id, name FROM sessions WHERE asset_id = ?1 AND id != ?2 AND alignment_state = " +
                                           std::to_string(static_cast<int>(AlignmentState::kAligned)) + " ORDER BY id",
                                   asset_id, session_id, SessionItem));
    if (!aligned.empty()) {
      return FailedPrecondition(what + " defines the frame of asset '" + asset_name + "' and " + aligned +
                                (aligned.find(" and ") == std::string::npos ? " is" : " are") +
                                " aligned in it; delete those first");
    }
    VLMA_ASSIGN_OR_RETURN(Statement reset, db.Prepare("UPDATE assets SET frame_session_id = 0 WHERE id = ?"));
    VLMA_RETURN_IF_ERROR(reset.Bind(1, asset_id).Run());
  }
  if (!cascade_references) {
    VLMA_ASSIGN_OR_RETURN(
        const std::string users,
        NameRows(db, "SELECT DISTINCT s.id, s.name FROM sessions s WHERE s.id != ?2 AND s.id IN ("
                     "SELECT session_id FROM alignment_relative WHERE reference_session_id = ?1 UNION "
                     "SELECT session_id FROM alignment_matches WHERE reference_session_id = ?1) ORDER BY s.id",
                 session_id, session_id, SessionItem));
    if (!users.empty()) {
      return FailedPrecondition(users + (users.find(" and ") == std::string::npos ? " was" : " were") +
                                " aligned against " + what + "; delete with force to remove their relative "
                                "trajectories and matches to it as well");
    }
    if (impl_->schema_version >= storage_internal::kChangesSchemaVersion) {
      VLMA_ASSIGN_OR_RETURN(
          const std::string compared,
          NameRows(db, "SELECT DISTINCT s.id, s.name FROM sessions s WHERE s.id != ?2 AND s.id IN ("
                       "SELECT session_id FROM change_reports WHERE reference_session_id = ?1) ORDER BY s.id",
                   session_id, session_id, SessionItem));
      if (!compared.empty()) {
        return FailedPrecondition("the change reports of " + compared + " use " + what +
                                  " as their reference; delete with force to remove those reports as well");
      }
    }
  }
  VLMA_ASSIGN_OR_RETURN(Statement del, db.Prepare("DELETE FROM sessions WHERE id = ?"));
  VLMA_RETURN_IF_ERROR(del.Bind(1, session_id).Run());
  return tx.Commit();
}

Result<Trajectory> Archive::LoadTrajectory(std::int64_t session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare("SELECT trajectory FROM sessions WHERE id = ?"));
  stmt.Bind(1, session_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("session " + std::to_string(session_id) + " not found");
  Result<Trajectory> trajectory = DecodeTrajectory(stmt.BlobView(0));
  VLMA_RETURN_IF_ERROR(WithSession(session_id, trajectory.status()));
  return trajectory;
}

Result<Calibration> Archive::LoadCalibration(std::int64_t session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare("SELECT calibration FROM sessions WHERE id = ?"));
  stmt.Bind(1, session_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("session " + std::to_string(session_id) + " not found");
  if (stmt.IsNull(0)) return NotFound("session " + std::to_string(session_id) + " has no calibration");
  Result<Calibration> calibration = DecodeCalibration(stmt.BlobView(0));
  VLMA_RETURN_IF_ERROR(WithSession(session_id, calibration.status()));
  return calibration;
}

Result<std::vector<KeyframeRecord>> Archive::LoadKeyframes(std::int64_t session_id, const KeyframeSelect& select) {
  const std::string sql = std::string("SELECT idx, stamp, pose, reference, ") +
                          (select.with_features ? "features" : "NULL") + ", " + (select.with_bow ? "bow" : "NULL") +
                          ", " + (select.with_scancontext ? "sc_rows" : "NULL") + ", sc_cols, sc_ring_key, " +
                          (select.with_scancontext ? "sc_matrix" : "NULL") + ", " +
                          (select.with_thumbnails ? "thumbnail" : "NULL") +
                          ", asset_pose FROM keyframes WHERE session_id = ?" +
                          (select.reference_only ? " AND reference = 1" : "") + " ORDER BY idx";
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(SessionAsset(db, session_id).status());
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(sql));
  stmt.Bind(1, session_id);
  std::vector<KeyframeRecord> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return out;
    Result<KeyframeRecord> k = ReadKeyframe(stmt);
    VLMA_RETURN_IF_ERROR(WithSession(session_id, k.status()));
    out.push_back(std::move(k).value());
  }
}

Result<std::vector<TimeNs>> Archive::ScanStamps(std::int64_t session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(SessionAsset(db, session_id).status());
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("SELECT stamp FROM scans WHERE session_id = ? ORDER BY idx"));
  stmt.Bind(1, session_id);
  std::vector<TimeNs> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return out;
    out.push_back(stmt.Int(0));
  }
}

namespace {

/// Runs `use(blob)` on scan `index` of a session (caller holds the lock).
template <class F>
auto WithScanBlob(Database& db, std::int64_t session_id, std::int64_t index, F use) -> decltype(use(BlobView{})) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("SELECT data FROM scans WHERE session_id = ? AND idx = ?"));
  stmt.Bind(1, session_id).Bind(2, index);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) {
    VLMA_RETURN_IF_ERROR(SessionAsset(db, session_id).status());
    return NotFound("session " + std::to_string(session_id) + " has no scan " + std::to_string(index));
  }
  return use(stmt.BlobView(0));
}

Result<PointCloud> DecodeStoredScan(std::int64_t session_id, std::int64_t index, BlobView blob) {
  Result<PointCloud> cloud = DecodeScan(blob);
  if (!cloud.ok()) {
    return cloud.status().WithContext("session " + std::to_string(session_id) + " scan " + std::to_string(index));
  }
  return cloud;
}

}  // namespace

Result<PointCloud> Archive::LoadScan(std::int64_t session_id, std::int64_t index) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return WithScanBlob(*impl_->db, session_id, index,
                      [&](BlobView blob) { return DecodeStoredScan(session_id, index, blob); });
}

Result<std::vector<PointCloud>> Archive::LoadScans(std::int64_t session_id, std::span<const std::int64_t> indices) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  std::vector<PointCloud> out;
  out.reserve(indices.size());
  for (const std::int64_t index : indices) {
    VLMA_ASSIGN_OR_RETURN(PointCloud cloud, WithScanBlob(db, session_id, index, [&](BlobView blob) {
                            return DecodeStoredScan(session_id, index, blob);
                          }));
    out.push_back(std::move(cloud));
  }
  return out;
}

Result<std::vector<std::uint8_t>> Archive::LoadScanBlob(std::int64_t session_id, std::int64_t index) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return WithScanBlob(*impl_->db, session_id, index,
                      [](BlobView blob) { return Result<std::vector<std::uint8_t>>(Blob(blob.begin(), blob.end())); });
}

}  // namespace vlma
