// Archive: change reports (changes between aligned sessions and their change maps).

#include <cmath>
#include <string>

#include "storage/archive.h"
#include "storage/archive_impl.h"
#include "storage/change_blobs.h"
#include "storage/schema.h"

namespace vlma {

using storage_internal::CheckFinite;
using storage_internal::Database;
using storage_internal::NowNs;
using storage_internal::RequireAsset;
using storage_internal::SessionAsset;
using storage_internal::Statement;
using storage_internal::Transaction;

namespace {

Status RequireChangeTables(const Archive::Impl& impl) {
  if (impl.schema_version >= storage_internal::kChangesSchemaVersion) return Status::Ok();
  return FailedPrecondition("this archive is opened at schema version " + std::to_string(impl.schema_version) +
                            ", change reports need version " +
                            std::to_string(storage_internal::kChangesSchemaVersion));
}

Status ValidateReport(const NewChangeReport& r) {
  const auto& changes = r.report.changes;
  const auto n = static_cast<std::int64_t>(changes.size());
  if (!r.thumbnails.empty() && r.thumbnails.size() != changes.size()) {
    return InvalidArgument(std::to_string(r.thumbnails.size()) + " thumbnail pairs for " + std::to_string(n) +
                           " changes");
  }
  for (std::int64_t i = 0; i < n; ++i) {
    const changes::Change& c = changes[static_cast<size_t>(i)];
    const std::string field = "change " + std::to_string(i);
    if (c.id != i) return InvalidArgument(field + " has id " + std::to_string(c.id) + " (ids must be 0..n-1 in order)");
    if (!c.center.allFinite() || !c.from_center.allFinite()) return InvalidArgument(field + " centre is not finite");
    if (c.box.isEmpty() || !c.box.min().allFinite() || !c.box.max().allFinite()) {
      return InvalidArgument(field + " bounding box is empty or not finite");
    }
    for (const double v : {c.area_m2, c.volume_m3, c.magnitude_m, c.max_magnitude_m, c.mean_distance_m, c.mean_lod_m,
                           c.confidence}) {
      VLMA_RETURN_IF_ERROR(CheckFinite(v, field + " figures"));
    }
  }
  for (size_t k = 0; k < r.report.cores.size(); ++k) {
    const auto& c = r.report.cores[k];
    if (!c.position.allFinite()) return InvalidArgument("change map point " + std::to_string(k) + " is not finite");
    if (c.change_id < -1 || c.change_id >= n) {
      return InvalidArgument("change map point " + std::to_string(k) + " has change_id " + std::to_string(c.change_id) +
                             " (the report has " + std::to_string(n) + " changes)");
    }
  }
  for (const double v : {r.report.median_lod_m, r.report.median_registration_sigma_m, r.report.total_ms}) {
    VLMA_RETURN_IF_ERROR(CheckFinite(v, "change report figures"));
  }
  return Status::Ok();
}

constexpr const char* kReportColumns =
    "SELECT r.id, r.session_id, r.reference_session_id, r.job_id, r.created_at, r.method, "
    "(SELECT count(*) FROM changes c WHERE c.report_id = r.id), r.map_points, r.measured_cores, r.open_loss_cores, "
    "r.open_gain_cores, r.unseen_cores, r.median_lod_m, r.median_registration_sigma_m, r.total_ms "
    "FROM change_reports r ";

ChangeReportRecord ReadReport(const Statement& s) {
  ChangeReportRecord r;
  r.id = s.Int(0);
  r.session_id = s.Int(1);
  r.reference_session_id = s.Int(2);
  r.job_id = s.Int(3);
  r.created_at = s.Int(4);
  r.method = s.Text(5);
  r.changes = s.Int(6);
  r.map_points = s.Int(7);
  r.measured_cores = s.Int(8);
  r.open_loss_cores = s.Int(9);
  r.open_gain_cores = s.Int(10);
  r.unseen_cores = s.Int(11);
  r.median_lod_m = s.Double(12);
  r.median_registration_sigma_m = s.Double(13);
  r.total_ms = s.Double(14);
  return r;
}

constexpr const char* kChangeColumns =
    "SELECT c.id, c.report_id, r.session_id, r.reference_session_id, r.created_at, c.change_index, c.kind, "
    "c.cx, c.cy, c.cz, c.from_x, c.from_y, c.from_z, c.min_x, c.min_y, c.min_z, c.max_x, c.max_y, c.max_z, "
    "c.area_m2, c.volume_m3, c.magnitude_m, c.max_magnitude_m, c.mean_distance_m, c.lod_m, c.confidence, c.cores, "
    "c.open_cores, c.reference_time, c.target_time";
constexpr const char* kChangeFrom = " FROM changes c JOIN change_reports r ON r.id = c.report_id ";

Result<ChangeRecord> ReadChange(const Statement& s) {
  ChangeRecord out;
  out.id = s.Int(0);
  out.report_id = s.Int(1);
  out.session_id = s.Int(2);
  out.reference_session_id = s.Int(3);
  out.created_at = s.Int(4);
  changes::Change& c = out.change;
  c.id = static_cast<int>(s.Int(5));
  const std::int64_t kind = s.Int(6);
  if (kind < 0 || kind > static_cast<std::int64_t>(changes::ChangeKind::kMoved)) {
    return DataLoss("change " + std::to_string(out.id) + ": unknown kind " + std::to_string(kind));
  }
  c.kind = static_cast<changes::ChangeKind>(kind);
  c.center = {s.Double(7), s.Double(8), s.Double(9)};
  c.from_center = {s.Double(10), s.Double(11), s.Double(12)};
  c.box = Eigen::AlignedBox3d(Eigen::Vector3d(s.Double(13), s.Double(14), s.Double(15)),
                              Eigen::Vector3d(s.Double(16), s.Double(17), s.Double(18)));
  c.area_m2 = s.Double(19);
  c.volume_m3 = s.Double(20);
  c.magnitude_m = s.Double(21);
  c.max_magnitude_m = s.Double(22);
  c.mean_distance_m = s.Double(23);
  c.mean_lod_m = s.Double(24);
  c.confidence = s.Double(25);
  c.cores = static_cast<int>(s.Int(26));
  c.open_cores = static_cast<int>(s.Int(27));
  c.reference_time = s.Int(28);
  c.target_time = s.Int(29);
  return out;
}

}  // namespace

Result<std::int64_t> Archive::StoreChangeReport(std::int64_t session_id, const NewChangeReport& report) {
  VLMA_RETURN_IF_ERROR(ValidateReport(report));
  const std::vector<std::uint8_t> map = EncodeChangeMap(report.report.cores);
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_RETURN_IF_ERROR(RequireChangeTables(*impl_));
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t asset, SessionAsset(db, session_id));
  if (report.reference_session_id == session_id) {
    return InvalidArgument("a change report's reference must be another session than " + std::to_string(session_id));
  }
  VLMA_ASSIGN_OR_RETURN(const std::int64_t ref_asset, SessionAsset(db, report.reference_session_id));
  if (ref_asset != asset) {
    return InvalidArgument("reference session " + std::to_string(report.reference_session_id) +
                           " belongs to another asset than session " + std::to_string(session_id));
  }
  VLMA_ASSIGN_OR_RETURN(Statement del,
                        db.Prepare("DELETE FROM change_reports WHERE session_id = ? AND reference_session_id = ?"));
  VLMA_RETURN_IF_ERROR(del.Bind(1, session_id).Bind(2, report.reference_session_id).Run());
  const auto& r = report.report;
  VLMA_ASSIGN_OR_RETURN(
      Statement ins,
      db.Prepare("INSERT INTO change_reports (session_id, reference_session_id, created_at, job_id, method, "
                 "measured_cores, open_loss_cores, open_gain_cores, unseen_cores, median_lod_m, "
                 "median_registration_sigma_m, total_ms, map_points, change_map) "
                 "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"));
  ins.Bind(1, session_id).Bind(2, report.reference_session_id).Bind(3, NowNs()).Bind(4, report.job_id);
  ins.Bind(5, changes::ChangeMethodName(r.method));
  ins.Bind(6, static_cast<std::int64_t>(r.measured_cores)).Bind(7, static_cast<std::int64_t>(r.open_loss_cores));
  ins.Bind(8, static_cast<std::int64_t>(r.open_gain_cores)).Bind(9, static_cast<std::int64_t>(r.unseen_cores));
  ins.Bind(10, r.median_lod_m).Bind(11, r.median_registration_sigma_m).Bind(12, r.total_ms);
  ins.Bind(13, static_cast<std::int64_t>(r.cores.size())).BindBlob(14, map);
  VLMA_RETURN_IF_ERROR(impl_->CountRow());
  VLMA_RETURN_IF_ERROR(ins.Run());
  const std::int64_t report_id = db.LastInsertRowId();
  VLMA_ASSIGN_OR_RETURN(
      Statement row,
      db.Prepare("INSERT INTO changes (report_id, change_index, kind, cx, cy, cz, from_x, from_y, from_z, min_x, min_y, "
                 "min_z, max_x, max_y, max_z, area_m2, volume_m3, magnitude_m, max_magnitude_m, mean_distance_m, lod_m, "
                 "confidence, cores, open_cores, reference_time, target_time, before_thumbnail, after_thumbnail) "
                 "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"));
  for (size_t i = 0; i < r.changes.size(); ++i) {
    const changes::Change& c = r.changes[i];
    row.Bind(1, report_id).Bind(2, c.id).Bind(3, static_cast<int>(c.kind));
    int k = 4;
    const double figures[] = {c.center.x(),     c.center.y(),     c.center.z(),     c.from_center.x(),
                              c.from_center.y(), c.from_center.z(), c.box.min().x(), c.box.min().y(),
                              c.box.min().z(),  c.box.max().x(),  c.box.max().y(),  c.box.max().z(),
                              c.area_m2,        c.volume_m3,      c.magnitude_m,    c.max_magnitude_m,
                              c.mean_distance_m, c.mean_lod_m,    c.confidence};
    for (const double v : figures) row.Bind(k++, v);
    row.Bind(23, c.cores).Bind(24, c.open_cores).Bind(25, c.reference_time).Bind(26, c.target_time);
    k = 27;
    const ChangeThumbnails* t = report.thumbnails.empty() ? nullptr : &report.thumbnails[i];
    if (t && !t->before_jpeg.empty()) {
      row.BindBlob(k++, t->before_jpeg);
    } else {
      row.BindNull(k++);
    }
    if (t && !t->after_jpeg.empty()) {
      row.BindBlob(k++, t->after_jpeg);
    } else {
      row.BindNull(k++);
    }
    VLMA_RETURN_IF_ERROR(impl_->CountRow());
    VLMA_RETURN_IF_ERROR(row.Run());
  }
  VLMA_RETURN_IF_ERROR(tx.Commit());
  return report_id;
}

Result<std::vector<ChangeReportRecord>> Archive::ListChangeReports(std::int64_t asset_id, std::int64_t session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_RETURN_IF_ERROR(RequireChangeTables(*impl_));
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  std::string sql = kReportColumns;
  if (session_id > 0) {
    VLMA_RETURN_IF_ERROR(SessionAsset(db, session_id).status());
    sql += "WHERE r.session_id = ?1 ORDER BY r.id";
  } else {
    VLMA_RETURN_IF_ERROR(RequireAsset(db, asset_id));
    sql += "JOIN sessions s ON s.id = r.session_id WHERE s.asset_id = ?1 ORDER BY r.id";
  }
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(sql));
  stmt.Bind(1, session_id > 0 ? session_id : asset_id);
  std::vector<ChangeReportRecord> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) break;
    out.push_back(ReadReport(stmt));
  }
  return out;
}

Result<ChangeReportRecord> Archive::FindChangeReport(std::int64_t session_id, std::int64_t reference_session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_RETURN_IF_ERROR(RequireChangeTables(*impl_));
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(std::string(kReportColumns) +
                                                           "WHERE r.session_id = ? AND r.reference_session_id = ?"));
  stmt.Bind(1, session_id).Bind(2, reference_session_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) {
    return NotFound("no change report of session " + std::to_string(session_id) + " against session " +
                    std::to_string(reference_session_id));
  }
  return ReadReport(stmt);
}

Result<std::vector<ChangeRecord>> Archive::ListChanges(const ChangeFilter& f) {
  if (f.region) {
    const auto& b = *f.region;
    if (!b.min().allFinite() || !b.max().allFinite()) return InvalidArgument("change region is not finite");
    if ((b.min().array() > b.max().array()).any()) return InvalidArgument("change region has min > max");
  }
  if (!(f.min_area_m2 >= 0)) return InvalidArgument("min_area_m2 must be >= 0");
  if (!(f.min_magnitude_m >= 0)) return InvalidArgument("min_magnitude_m must be >= 0");
  if (f.limit < 0) return InvalidArgument("limit must be >= 0");
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_RETURN_IF_ERROR(RequireChangeTables(*impl_));
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(RequireAsset(db, f.asset_id));
  std::string sql = std::string(kChangeColumns) + kChangeFrom +
                    "JOIN sessions s ON s.id = r.session_id WHERE s.asset_id = ?1 AND c.id > ?2 "
                    "AND c.area_m2 >= ?3 AND c.magnitude_m >= ?4";
  if (f.session_id > 0) sql += " AND r.session_id = ?5";
  if (f.reference_session_id > 0) sql += " AND r.reference_session_id = ?6";
  if (f.kind) sql += " AND c.kind = ?7";
  if (f.region) {
    sql += " AND c.max_x >= ?8 AND c.min_x <= ?9 AND c.max_y >= ?10 AND c.min_y <= ?11 AND c.max_z >= ?12 AND "
           "c.min_z <= ?13";
  }
  sql += " ORDER BY c.id";
  if (f.limit > 0) sql += " LIMIT ?14";
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(sql));
  stmt.Bind(1, f.asset_id).Bind(2, f.after_id).Bind(3, f.min_area_m2).Bind(4, f.min_magnitude_m);
  if (f.session_id > 0) stmt.Bind(5, f.session_id);
  if (f.reference_session_id > 0) stmt.Bind(6, f.reference_session_id);
  if (f.kind) stmt.Bind(7, static_cast<int>(*f.kind));
  if (f.region) {
    for (int a = 0; a < 3; ++a) stmt.Bind(8 + 2 * a, f.region->min()[a]).Bind(9 + 2 * a, f.region->max()[a]);
  }
  if (f.limit > 0) stmt.Bind(14, f.limit);
  std::vector<ChangeRecord> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) break;
    VLMA_ASSIGN_OR_RETURN(ChangeRecord c, ReadChange(stmt));
    out.push_back(std::move(c));
  }
  return out;
}

Result<ChangeRecord> Archive::GetChange(std::int64_t change_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_RETURN_IF_ERROR(RequireChangeTables(*impl_));
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        impl_->db->Prepare(std::string(kChangeColumns) + ", c.before_thumbnail, c.after_thumbnail" +
                                           kChangeFrom + "WHERE c.id = ?"));
  stmt.Bind(1, change_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("change " + std::to_string(change_id) + " not found");
  VLMA_ASSIGN_OR_RETURN(ChangeRecord c, ReadChange(stmt));
  if (!stmt.IsNull(30)) c.thumbnails.before_jpeg = stmt.Blob(30);
  if (!stmt.IsNull(31)) c.thumbnails.after_jpeg = stmt.Blob(31);
  return c;
}

Result<std::vector<changes::CorePoint>> Archive::LoadChangeMap(std::int64_t report_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_RETURN_IF_ERROR(RequireChangeTables(*impl_));
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare("SELECT change_map FROM change_reports WHERE id = ?"));
  stmt.Bind(1, report_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("change report " + std::to_string(report_id) + " not found");
  auto cores = DecodeChangeMap(stmt.BlobView(0));
  if (!cores.ok()) return cores.status().WithContext("change report " + std::to_string(report_id));
  return cores;
}

}  // namespace vlma
