// Archive: the integrity check of `vlma-server check` and start-up, and online backup /
// restore of the archive file.

#include <fcntl.h>
#include <unistd.h>

#include <chrono>
#include <functional>
#include <system_error>
#include <thread>
#include <utility>

#include "align/vocabulary.h"
#include "storage/archive.h"
#include "storage/archive_impl.h"
#include "storage/blobs.h"
#include "storage/scan_codec.h"
#include "storage/schema.h"

namespace vlma {

using storage_internal::Database;
using storage_internal::Statement;
using storage_internal::Transaction;

namespace {

namespace fs = std::filesystem;
constexpr size_t kMaxListed = 100;

/// Collects problems (the first kMaxListed listed, all counted).
struct Problems {
  CheckReport* report;
  void Add(std::string p) {
    ++report->problem_count;
    if (report->problems.size() < kMaxListed) report->problems.push_back(std::move(p));
  }
};

/// Runs `sql` and adds `describe(row)` as a problem for every row it returns.
Status RowsAreProblems(Database& db, const std::string& sql, Problems& problems,
                       const std::function<std::string(const Statement&)>& describe) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(sql));
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return Status::Ok();
    problems.Add(describe(stmt));
  }
}

/// PRAGMA quick_check / integrity_check: every row but a single "ok" is a problem; a file
/// too damaged to run it at all is one too.
Status SqliteCheck(Database& db, CheckDepth depth, Problems& problems) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare(depth == CheckDepth::kFull ? "PRAGMA integrity_check(100)" : "PRAGMA quick_check(100)"));
  for (;;) {
    Result<bool> row = stmt.Step();
    if (!row.ok()) {
      if (row.status().code() != StatusCode::kDataLoss) return row.status();
      problems.Add(row.status().message());
      return Status::Ok();
    }
    if (!*row) return Status::Ok();
    if (stmt.Text(0) != "ok") problems.Add("sqlite: " + stmt.Text(0));
  }
}

std::string Int(const Statement& s, int col) { return std::to_string(s.Int(col)); }

/// The archive's own invariants, beyond what SQLite's constraints enforce.
Status ReferenceChecks(Database& db, Problems& problems) {
  const std::string root = std::to_string(static_cast<int>(AlignmentState::kRoot));
  VLMA_RETURN_IF_ERROR(RowsAreProblems(
      db, "PRAGMA foreign_key_check", problems, [](const Statement& s) {
        return "table " + s.Text(0) + " row " + Int(s, 1) + " references a missing row of " + s.Text(2);
      }));
  VLMA_RETURN_IF_ERROR(RowsAreProblems(
      db,
      "SELECT a.name, a.frame_session_id FROM assets a LEFT JOIN sessions s ON s.id = a.frame_session_id "
      "WHERE a.frame_session_id != 0 AND (s.id IS NULL OR s.asset_id != a.id OR s.alignment_state != " + root + ")",
      problems, [](const Statement& s) {
        return "asset '" + s.Text(0) + "': its frame session " + Int(s, 1) +
               " is missing, of another asset, or not in state root";
      }));
  VLMA_RETURN_IF_ERROR(RowsAreProblems(
      db,
      "SELECT s.id FROM sessions s JOIN assets a ON a.id = s.asset_id WHERE s.alignment_state = " + root +
          " AND a.frame_session_id != s.id",
      problems, [](const Statement& s) { return "session " + Int(s, 0) + " is root but not its asset's frame session"; }));
  VLMA_RETURN_IF_ERROR(RowsAreProblems(
      db,
      "SELECT id FROM sessions WHERE alignment_state IN (" +
          std::to_string(static_cast<int>(AlignmentState::kAligned)) + ", " +
          std::to_string(static_cast<int>(AlignmentState::kNoOverlap)) + ") AND id NOT IN (SELECT session_id FROM alignments)",
      problems, [](const Statement& s) { return "session " + Int(s, 0) + " has an alignment state but no stored alignment"; }));
  VLMA_RETURN_IF_ERROR(RowsAreProblems(
      db,
      "SELECT x.session_id, x.reference_session_id FROM (SELECT session_id, reference_session_id FROM alignment_relative "
      "UNION SELECT session_id, reference_session_id FROM alignment_matches) x JOIN sessions a ON a.id = x.session_id "
      "JOIN sessions b ON b.id = x.reference_session_id WHERE a.asset_id != b.asset_id",
      problems, [](const Statement& s) {
        return "session " + Int(s, 0) + " is aligned against session " + Int(s, 1) + " of another asset";
      }));
  VLMA_RETURN_IF_ERROR(RowsAreProblems(
      db,
      "SELECT s.id, s.num_scans, (SELECT count(*) FROM scans WHERE session_id = s.id), s.num_keyframes, "
      "(SELECT count(*) FROM keyframes WHERE session_id = s.id) FROM sessions s WHERE s.num_scans != "
      "(SELECT count(*) FROM scans WHERE session_id = s.id) OR s.num_keyframes != "
      "(SELECT count(*) FROM keyframes WHERE session_id = s.id)",
      problems, [](const Statement& s) {
        return "session " + Int(s, 0) + " records " + Int(s, 1) + " scans and " + Int(s, 3) + " keyframes but has " +
               Int(s, 2) + " and " + Int(s, 4);
      }));
  return Status::Ok();
}

/// Decodes every blob of one query: `decode(stmt)` returns the first failure of a row.
Status DecodeAll(Database& db, const std::string& sql, CheckReport& report, Problems& problems,
                 const std::function<Status(const Statement&, size_t*)>& decode) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(sql));
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return Status::Ok();
    size_t blobs = 0;
    const Status s = decode(stmt, &blobs);
    report.blobs_checked += blobs;
    if (!s.ok()) problems.Add(s.message());
  }
}

template <class R>
Status Named(const R& r, const std::string& what) {
  return r.ok() ? Status::Ok() : r.status().WithContext(what);
}

Status BlobChecks(Database& db, CheckReport& report, Problems& problems) {
  if (Status st = DecodeAll(db, "SELECT id, vocabulary FROM assets WHERE vocabulary IS NOT NULL", report, problems,
                                 [](const Statement& s, size_t* n) {
                                   *n = 1;
                                   return Named(Vocabulary::Deserialize(s.BlobView(1)), "asset " + Int(s, 0) + " vocabulary");
                                 });
      !st.ok()) {
    return st;
  }
  if (Status st = DecodeAll(db, "SELECT id, trajectory, calibration FROM sessions", report, problems,
                                 [](const Statement& s, size_t* n) {
                                   const std::string what = "session " + Int(s, 0);
                                   *n = 1;
                                   VLMA_RETURN_IF_ERROR(Named(DecodeTrajectory(s.BlobView(1)), what + " trajectory"));
                                   if (s.IsNull(2)) return Status::Ok();
                                   *n = 2;
                                   return Named(DecodeCalibration(s.BlobView(2)), what + " calibration");
                                 });
      !st.ok()) {
    return st;
  }
  if (Status st = DecodeAll(db, "SELECT session_id, idx, data FROM scans", report, problems,
                                 [](const Statement& s, size_t* n) {
                                   *n = 1;
                                   return Named(InspectScan(s.BlobView(2)), "session " + Int(s, 0) + " scan " + Int(s, 1));
                                 });
      !st.ok()) {
    return st;
  }
  if (Status st = DecodeAll(
      db, "SELECT session_id, idx, pose, features, bow, sc_rows, sc_cols, sc_matrix, asset_pose FROM keyframes", report,
      problems, [](const Statement& s, size_t* n) {
        const std::string what = "session " + Int(s, 0) + " keyframe " + Int(s, 1);
        *n = 1;
        VLMA_RETURN_IF_ERROR(Named(DecodePose(s.BlobView(2)), what + " pose"));
        if (!s.IsNull(3)) {
          ++*n;
          VLMA_RETURN_IF_ERROR(Named(DecodeFeatures(s.BlobView(3)), what + " features"));
        }
        if (!s.IsNull(4)) {
          ++*n;
          VLMA_RETURN_IF_ERROR(Named(DecodeBow(s.BlobView(4)), what + " BoW"));
        }
        if (!s.IsNull(7)) {
          ++*n;
          VLMA_RETURN_IF_ERROR(Named(DecodeMatrix(s.BlobView(7), s.Int(5), s.Int(6)), what + " ScanContext"));
        }
        if (!s.IsNull(8)) {
          ++*n;
          VLMA_RETURN_IF_ERROR(Named(DecodePose(s.BlobView(8)), what + " asset pose"));
        }
        return Status::Ok();
      });
      !st.ok()) {
    return st;
  }
  VLMA_ASSIGN_OR_RETURN(const std::int64_t version, db.QueryInt("PRAGMA user_version"));
  const std::string support = version >= storage_internal::kPoseSupportSchemaVersion ? "support" : "NULL";
  const std::string covariance = version >= storage_internal::kPoseCovarianceSchemaVersion ? "covariance" : "NULL";
  if (Status st = DecodeAll(db, "SELECT session_id, spline, samples, " + support + ", " + covariance + " FROM alignments",
                            report, problems,
                                 [](const Statement& s, size_t* n) {
                                   const std::string what = "alignment of session " + Int(s, 0);
                                   *n = 2;
                                   VLMA_RETURN_IF_ERROR(Named(DecodeSplineParameters(s.BlobView(1)), what + " spline"));
                                   VLMA_RETURN_IF_ERROR(Named(DecodeTrajectory(s.BlobView(2)), what + " samples"));
                                   if (!s.IsNull(3)) {
                                     ++*n;
                                     VLMA_RETURN_IF_ERROR(Named(DecodePoseSupport(s.BlobView(3)), what + " pose support"));
                                   }
                                   if (s.IsNull(4)) return Status::Ok();
                                   ++*n;
                                   return Named(DecodePoseCovariances(s.BlobView(4)), what + " pose covariance");
                                 });
      !st.ok()) {
    return st;
  }
  if (Status st = DecodeAll(db, "SELECT session_id, row, trajectory FROM alignment_relative", report, problems,
                                 [](const Statement& s, size_t* n) {
                                   *n = 1;
                                   return Named(DecodeTrajectory(s.BlobView(2)),
                                                "session " + Int(s, 0) + " relative trajectory " + Int(s, 1));
                                 });
      !st.ok()) {
    return st;
  }
  return DecodeAll(db, "SELECT session_id, row, T_ref_target, T_frame_target FROM alignment_matches", report, problems,
                   [](const Statement& s, size_t* n) {
                     const std::string what = "session " + Int(s, 0) + " match " + Int(s, 1);
                     *n = 2;
                     VLMA_RETURN_IF_ERROR(Named(DecodePose(s.BlobView(2)), what + " T_ref_target"));
                     return Named(DecodePose(s.BlobView(3)), what + " T_frame_target");
                   });
}

Status CountRows(Database& db, CheckReport& report) {
  VLMA_ASSIGN_OR_RETURN(const std::int64_t sessions, db.QueryInt("SELECT count(*) FROM sessions"));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t scans, db.QueryInt("SELECT count(*) FROM scans"));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t keyframes, db.QueryInt("SELECT count(*) FROM keyframes"));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t alignments, db.QueryInt("SELECT count(*) FROM alignments"));
  report.sessions = static_cast<size_t>(sessions);
  report.scans = static_cast<size_t>(scans);
  report.keyframes = static_cast<size_t>(keyframes);
  report.alignments = static_cast<size_t>(alignments);
  return Status::Ok();
}

// ---------------------------------------------------------------- backup helpers

Status FsyncPath(const fs::path& path, bool directory) {
  const int fd = ::open(path.c_str(), (directory ? O_RDONLY | O_DIRECTORY : O_RDWR) | O_CLOEXEC);
  if (fd < 0) return Internal("cannot open " + path.string() + " to fsync it");
  const int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) return Internal("cannot fsync " + path.string());
  return Status::Ok();
}

/// The vlma archive at `path`, opened for reading; FAILED_PRECONDITION when it is not one or
/// is newer than this build.
Result<std::unique_ptr<Database>> OpenVlmaFile(const fs::path& path, const std::string& what) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return NotFound(what + " '" + path.string() + "' does not exist");
  VLMA_ASSIGN_OR_RETURN(std::unique_ptr<Database> db, Database::Open(path, false, true));
  sqlite3_busy_timeout(db->handle(), 30000);
  VLMA_ASSIGN_OR_RETURN(const std::int64_t app_id, db->QueryInt("PRAGMA application_id"));
  if (app_id != storage_internal::kApplicationId) {
    return FailedPrecondition(what + " '" + path.string() + "' is not a vlma archive (application_id " +
                              std::to_string(app_id) + ")");
  }
  VLMA_ASSIGN_OR_RETURN(const std::int64_t version, db->QueryInt("PRAGMA user_version"));
  if (version > storage_internal::LatestSchemaVersion()) {
    return FailedPrecondition(what + " '" + path.string() + "' has schema version " + std::to_string(version) +
                              ", newer than the version " + std::to_string(storage_internal::LatestSchemaVersion()) +
                              " this build supports");
  }
  return db;
}

/// SQLite online backup of `from` into a new file `to` (one step: one read transaction, so
/// the copy is one consistent snapshot), then rollback-journal mode (a single file).
Status CopyDatabase(Database& from, const fs::path& to) {
  VLMA_ASSIGN_OR_RETURN(std::unique_ptr<Database> dest, Database::Open(to, true));
  for (int attempt = 0;; ++attempt) {
    sqlite3_backup* b = sqlite3_backup_init(dest->handle(), "main", from.handle(), "main");
    if (b == nullptr) return storage_internal::SqliteError(dest->handle(), sqlite3_errcode(dest->handle()), "backup");
    const int rc = sqlite3_backup_step(b, -1);
    sqlite3_backup_finish(b);
    if (rc == SQLITE_DONE) break;
    if ((rc == SQLITE_BUSY || rc == SQLITE_LOCKED) && attempt < 100) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      continue;
    }
    return storage_internal::SqliteError(from.handle(), rc, "online backup");
  }
  VLMA_ASSIGN_OR_RETURN(const std::string mode, dest->QueryText("PRAGMA journal_mode = DELETE"));
  if (mode != "delete") return Internal("backup copy: cannot leave WAL mode (got '" + mode + "')");
  VLMA_ASSIGN_OR_RETURN(const std::string check, dest->QueryText("PRAGMA integrity_check(1)"));
  if (check != "ok") return DataLoss("the backup copy fails its integrity check: " + check);
  return Status::Ok();
}

fs::path TempBeside(const fs::path& target) {
  return target.string() + ".tmp" + std::to_string(::getpid());
}

}  // namespace

Result<CheckReport> Archive::Check(CheckDepth depth) {
  const auto start = std::chrono::steady_clock::now();
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  CheckReport report;
  report.depth = depth;
  Problems problems{&report};
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kRead));
  VLMA_RETURN_IF_ERROR(SqliteCheck(db, depth, problems));
  if (report.problem_count == 0) {  // a damaged b-tree makes the row checks meaningless
    VLMA_RETURN_IF_ERROR(CountRows(db, report));
    VLMA_RETURN_IF_ERROR(ReferenceChecks(db, problems));
    if (depth == CheckDepth::kFull) VLMA_RETURN_IF_ERROR(BlobChecks(db, report, problems));
  }
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

Status Archive::Backup(const fs::path& db_file, const fs::path& out_file) {
  std::error_code ec;
  if (fs::exists(out_file, ec)) return AlreadyExists("backup file '" + out_file.string() + "' exists");
  if (out_file.has_parent_path() && !fs::is_directory(out_file.parent_path(), ec)) {
    return NotFound("directory '" + out_file.parent_path().string() + "' does not exist");
  }
  VLMA_ASSIGN_OR_RETURN(std::unique_ptr<Database> source, OpenVlmaFile(db_file, "archive"));
  const fs::path tmp = TempBeside(out_file);
  fs::remove(tmp, ec);
  Status s = CopyDatabase(*source, tmp);
  if (s.ok()) s = FsyncPath(tmp, false);
  if (s.ok() && ::rename(tmp.c_str(), out_file.c_str()) != 0) s = Internal("cannot rename the backup to " + out_file.string());
  if (!s.ok()) {
    fs::remove(tmp, ec);
    return s;
  }
  return FsyncPath(out_file.has_parent_path() ? out_file.parent_path() : fs::path("."), true);
}

Status Archive::Restore(const fs::path& backup_file, const fs::path& db_file) {
  std::error_code ec;
  for (const std::string suffix : {"", "-wal", "-shm"}) {
    if (fs::exists(db_file.string() + suffix, ec)) {
      return AlreadyExists("'" + db_file.string() + suffix + "' exists; restore into a new data directory");
    }
  }
  VLMA_ASSIGN_OR_RETURN(std::unique_ptr<Database> source, OpenVlmaFile(backup_file, "backup"));
  VLMA_ASSIGN_OR_RETURN(const std::string check, source->QueryText("PRAGMA integrity_check(1)"));
  if (check != "ok") return DataLoss("backup '" + backup_file.string() + "' fails its integrity check: " + check);
  if (db_file.has_parent_path()) {
    fs::create_directories(db_file.parent_path(), ec);
    if (ec) return Internal("cannot create " + db_file.parent_path().string() + ": " + ec.message());
  }
  const fs::path tmp = TempBeside(db_file);
  fs::remove(tmp, ec);
  Status s = CopyDatabase(*source, tmp);
  if (s.ok()) s = FsyncPath(tmp, false);
  if (s.ok() && ::rename(tmp.c_str(), db_file.c_str()) != 0) s = Internal("cannot rename the restored file to " + db_file.string());
  if (!s.ok()) {
    fs::remove(tmp, ec);
    return s;
  }
  VLMA_RETURN_IF_ERROR(FsyncPath(db_file.has_parent_path() ? db_file.parent_path() : fs::path("."), true));
  // Opening migrates the copy to this build's schema and turns WAL on again.
  return Archive::Open(db_file).status();
}

}  // namespace vlma
