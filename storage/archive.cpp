// Archive: opening/migration, names and options, assets, sizes and integrity, and the
// storage_internal helpers the archive's files share. Sessions are in archive_sessions.cpp,
// alignment in archive_alignment.cpp, jobs and uploads in archive_jobs.cpp.

#include "storage/archive.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <system_error>
#include <utility>

#include "core/se3.h"
#include "storage/archive_impl.h"
#include "storage/blobs.h"
#include "storage/schema.h"

namespace vlma {

using storage_internal::Database;
using storage_internal::Statement;
using storage_internal::Transaction;

namespace storage_internal {

TimeNs NowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

Status CheckPose(const Pose& T, const std::string& field) {
  if (IsValidPose(T)) return Status::Ok();
  return InvalidArgument(field + " is not a finite rigid transform");
}

Status CheckFinite(double v, const std::string& field) {
  if (std::isfinite(v)) return Status::Ok();
  return InvalidArgument(field + " must be finite, got " + std::to_string(v));
}

Result<std::int64_t> SessionAsset(Database& db, std::int64_t session_id) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("SELECT asset_id FROM sessions WHERE id = ?"));
  stmt.Bind(1, session_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("session " + std::to_string(session_id) + " not found");
  return stmt.Int(0);
}

Status RequireAsset(Database& db, std::int64_t asset_id) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("SELECT 1 FROM assets WHERE id = ?"));
  stmt.Bind(1, asset_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("asset " + std::to_string(asset_id) + " not found");
  return Status::Ok();
}


Result<AssetState> ReadAssetState(Database& db, std::int64_t asset_id) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare("SELECT frame_session_id, vocabulary IS NOT NULL FROM assets WHERE id = ?"));
  stmt.Bind(1, asset_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("asset " + std::to_string(asset_id) + " not found");
  return AssetState{stmt.Int(0), stmt.Int(1) != 0};
}

Result<std::uint64_t> VocabularyFingerprint(std::span<const std::uint8_t> bytes, const std::string& field) {
  Result<Vocabulary> vocabulary = Vocabulary::Deserialize(bytes);
  if (!vocabulary.ok()) return InvalidArgument(field + ": " + vocabulary.status().message());
  return vocabulary->fingerprint();
}

}  // namespace storage_internal

using storage_internal::AssetState;
using storage_internal::NowNs;
using storage_internal::ReadAssetState;
using storage_internal::VocabularyFingerprint;

Status Archive::Impl::CountRow() {
  if (options.testing_fail_after_rows >= 0 && rows_written >= options.testing_fail_after_rows) {
    return Internal("testing fault injection: row write " + std::to_string(rows_written + 1) + " failed");
  }
  ++rows_written;
  return Status::Ok();
}

namespace {

constexpr const char* kAlignmentStateNames[] = {"pending", "root", "aligned", "no_overlap", "failed"};
constexpr const char* kJobStateNames[] = {"queued", "running", "succeeded", "failed", "cancelled", "interrupted"};
constexpr const char* kUploadStateNames[] = {"open", "committed", "aborted"};
constexpr const char* kTokenRoleNames[] = {"reader", "uploader", "admin"};

template <class E, size_t N>
Result<E> ParseEnum(std::string_view name, const char* const (&names)[N], const char* what) {
  for (size_t i = 0; i < N; ++i) {
    if (name == names[i]) return static_cast<E>(i);
  }
  return InvalidArgument("unknown " + std::string(what) + " '" + std::string(name) + "'");
}

bool IsNameChar(char c) {
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' || c == '_' ||
         c == '-';
}

constexpr const char* kAssetColumns =
    "SELECT a.id, a.name, a.created_at, a.frame_session_id, a.vocabulary IS NOT NULL, a.vocabulary_fingerprint, "
    "(SELECT count(*) FROM sessions s WHERE s.asset_id = a.id), a.display_name, a.description FROM assets a ";

AssetRecord ReadAsset(const Statement& stmt) {
  AssetRecord a;
  a.id = stmt.Int(0);
  a.name = stmt.Text(1);
  a.created_at = stmt.Int(2);
  a.frame_session_id = stmt.Int(3);
  a.has_vocabulary = stmt.Int(4) != 0;
  a.vocabulary_fingerprint = static_cast<std::uint64_t>(stmt.Int(5));
  a.num_sessions = static_cast<size_t>(stmt.Int(6));
  a.display_name = stmt.Text(7);
  a.description = stmt.Text(8);
  return a;
}

std::uint64_t FileSize(const std::filesystem::path& path) {
  std::error_code ec;
  const std::uintmax_t size = std::filesystem::file_size(path, ec);
  return ec ? 0 : static_cast<std::uint64_t>(size);
}

}  // namespace

// ---------------------------------------------------------------- names, options

const char* AlignmentStateName(AlignmentState state) { return kAlignmentStateNames[static_cast<int>(state)]; }
const char* JobStateName(JobState state) { return kJobStateNames[static_cast<int>(state)]; }
const char* UploadStateName(UploadState state) { return kUploadStateNames[static_cast<int>(state)]; }
Result<AlignmentState> ParseAlignmentState(std::string_view name) {
  return ParseEnum<AlignmentState>(name, kAlignmentStateNames, "alignment state");
}
Result<JobState> ParseJobState(std::string_view name) { return ParseEnum<JobState>(name, kJobStateNames, "job state"); }
Result<UploadState> ParseUploadState(std::string_view name) {
  return ParseEnum<UploadState>(name, kUploadStateNames, "upload state");
}
const char* TokenRoleName(TokenRole role) { return kTokenRoleNames[static_cast<int>(role)]; }
Result<TokenRole> ParseTokenRole(std::string_view name) {
  return ParseEnum<TokenRole>(name, kTokenRoleNames, "token role (reader, uploader or admin)");
}

Status ValidateArchiveName(std::string_view name, std::string_view field) {
  if (name.empty() || name.size() > 128) {
    return InvalidArgument(std::string(field) + " must have 1-128 characters, got " + std::to_string(name.size()));
  }
  for (char c : name) {
    if (!IsNameChar(c)) {
      return InvalidArgument(std::string(field) + " '" + std::string(name) +
                             "' may only contain letters, digits, '.', '_' and '-'");
    }
  }
  return Status::Ok();
}

Status ArchiveOptions::Validate() const {
  if (busy_timeout_ms < 0) return InvalidArgument("ArchiveOptions.busy_timeout_ms must be >= 0");
  if (testing_schema_version < 0 || testing_schema_version > storage_internal::LatestSchemaVersion()) {
    return InvalidArgument("ArchiveOptions.testing_schema_version must be in [0, " +
                           std::to_string(storage_internal::LatestSchemaVersion()) + "]");
  }
  if (testing_fail_after_rows < -1) return InvalidArgument("ArchiveOptions.testing_fail_after_rows must be >= -1");
  if (testing_max_page_count < 0) return InvalidArgument("ArchiveOptions.testing_max_page_count must be >= 0");
  return Status::Ok();
}

// ---------------------------------------------------------------- open

Archive::Archive(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Archive::~Archive() = default;

Result<std::unique_ptr<Archive>> Archive::Open(const std::filesystem::path& db_file, const ArchiveOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  const std::string where = "archive '" + db_file.string() + "'";
  std::error_code ec;
  const bool exists = std::filesystem::exists(db_file, ec);
  if (exists && std::filesystem::is_directory(db_file, ec)) return InvalidArgument(where + " is a directory");
  if (!exists && !options.create_if_missing) return NotFound(where + " does not exist");
  const std::filesystem::path parent = db_file.parent_path();
  if (!exists && !parent.empty() && !std::filesystem::is_directory(parent, ec)) {
    return NotFound(where + ": directory '" + parent.string() + "' does not exist");
  }
  auto impl = std::make_unique<Impl>();
  impl->path = db_file;
  impl->options = options;
  Result<std::unique_ptr<Database>> db = Database::Open(db_file, options.create_if_missing);
  if (!db.ok()) return db.status().WithContext("cannot open " + where);
  impl->db = std::move(db).value();
  Database& d = *impl->db;
  sqlite3_busy_timeout(d.handle(), options.busy_timeout_ms);
  const Status is_archive = storage_internal::CheckApplicationId(d, db_file);  // before WAL changes the file
  if (!is_archive.ok()) {
    return is_archive.code() == StatusCode::kFailedPrecondition ? is_archive
                                                                : is_archive.WithContext("cannot open " + where);
  }
  Result<std::string> mode = d.QueryText("PRAGMA journal_mode = WAL");
  if (!mode.ok()) return mode.status().WithContext("cannot open " + where);
  if (*mode != "wal") return FailedPrecondition(where + ": WAL journal mode unavailable (got '" + *mode + "')");
  VLMA_RETURN_IF_ERROR(d.Exec("PRAGMA foreign_keys = ON"));
  VLMA_RETURN_IF_ERROR(d.Exec(options.synchronous_full ? "PRAGMA synchronous = FULL" : "PRAGMA synchronous = NORMAL"));
  if (options.testing_max_page_count > 0) {
    VLMA_RETURN_IF_ERROR(d.QueryInt("PRAGMA max_page_count = " + std::to_string(options.testing_max_page_count)).status());
  }
  VLMA_RETURN_IF_ERROR(storage_internal::MigrateSchema(d, options.testing_schema_version, db_file));
  VLMA_ASSIGN_OR_RETURN(const std::int64_t version, d.QueryInt("PRAGMA user_version"));
  impl->schema_version = static_cast<int>(version);
  return std::unique_ptr<Archive>(new Archive(std::move(impl)));
}

int Archive::SchemaVersion() const { return impl_->schema_version; }
int Archive::LatestSchemaVersion() { return storage_internal::LatestSchemaVersion(); }
const std::filesystem::path& Archive::path() const { return impl_->path; }

// ---------------------------------------------------------------- assets

Result<std::int64_t> Archive::CreateAsset(const std::string& name, const std::string& display_name,
                                          const std::string& description) {
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(name, "asset name"));
  if (display_name.size() > 256) return InvalidArgument("asset display_name is longer than 256 bytes");
  if (description.size() > 16384) return InvalidArgument("asset description is longer than 16 KiB");
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare("INSERT INTO assets (name, display_name, description, "
                                                           "created_at) VALUES (?, ?, ?, ?)"));
  Status s = stmt.Bind(1, name).Bind(2, display_name).Bind(3, description).Bind(4, NowNs()).Run();
  if (s.code() == StatusCode::kAlreadyExists) return AlreadyExists("asset '" + name + "' already exists");
  VLMA_RETURN_IF_ERROR(s);
  return impl_->db->LastInsertRowId();
}

Result<AssetRecord> Archive::GetAsset(std::int64_t asset_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(std::string(kAssetColumns) + "WHERE a.id = ?"));
  stmt.Bind(1, asset_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("asset " + std::to_string(asset_id) + " not found");
  return ReadAsset(stmt);
}

Result<AssetRecord> Archive::FindAsset(const std::string& name) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(std::string(kAssetColumns) + "WHERE a.name = ?"));
  stmt.Bind(1, name);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("asset '" + name + "' not found");
  return ReadAsset(stmt);
}

Result<std::vector<AssetRecord>> Archive::ListAssets() {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(std::string(kAssetColumns) + "ORDER BY a.name"));
  std::vector<AssetRecord> out;
  for (;;) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return out;
    out.push_back(ReadAsset(stmt));
  }
}

Status Archive::SetAssetVocabulary(std::int64_t asset_id, std::span<const std::uint8_t> bytes) {
  VLMA_ASSIGN_OR_RETURN(const std::uint64_t fingerprint, VocabularyFingerprint(bytes, "vocabulary"));
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_ASSIGN_OR_RETURN(const AssetState asset, ReadAssetState(db, asset_id));
  if (asset.has_vocabulary) {
    return FailedPrecondition("asset " + std::to_string(asset_id) + " already has a vocabulary (it is set once)");
  }
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare("UPDATE assets SET vocabulary = ?, vocabulary_fingerprint = ? WHERE id = ?"));
  VLMA_RETURN_IF_ERROR(stmt.BindBlob(1, bytes).Bind(2, static_cast<std::int64_t>(fingerprint)).Bind(3, asset_id).Run());
  return tx.Commit();
}

Result<Vocabulary> Archive::GetAssetVocabulary(std::int64_t asset_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare("SELECT vocabulary FROM assets WHERE id = ?"));
  stmt.Bind(1, asset_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("asset " + std::to_string(asset_id) + " not found");
  if (stmt.IsNull(0)) return NotFound("asset " + std::to_string(asset_id) + " has no vocabulary");
  Result<Vocabulary> vocabulary = Vocabulary::Deserialize(stmt.BlobView(0));
  if (!vocabulary.ok()) return vocabulary.status().WithContext("asset " + std::to_string(asset_id));
  return vocabulary;
}

// ---------------------------------------------------------------- sizes, integrity

Result<std::uint64_t> Archive::SizeBytes() {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return FileSize(impl_->path) + FileSize(impl_->path.string() + "-wal");
}

Result<std::int64_t> Archive::SessionBytes(std::int64_t session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(
      Statement stmt,
      impl_->db->Prepare(
          "SELECT length(s.trajectory) + coalesce(length(s.calibration), 0)"
          " + coalesce((SELECT sum(length(pose) + coalesce(length(features), 0) + coalesce(length(bow), 0)"
          "   + coalesce(length(sc_matrix), 0) + coalesce(length(thumbnail), 0) + coalesce(length(asset_pose), 0))"
          "   FROM keyframes WHERE session_id = s.id), 0)"
          " + coalesce((SELECT sum(length(data)) FROM scans WHERE session_id = s.id), 0)"
          " + coalesce((SELECT length(spline) + length(samples) FROM alignments WHERE session_id = s.id), 0)"
          " + coalesce((SELECT sum(length(trajectory)) FROM alignment_relative WHERE session_id = s.id), 0)"
          " + coalesce((SELECT sum(length(T_ref_target) + length(T_frame_target)) FROM alignment_matches"
          "   WHERE session_id = s.id), 0)"
          " FROM sessions s WHERE s.id = ?"));
  stmt.Bind(1, session_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("session " + std::to_string(session_id) + " not found");
  return stmt.Int(0);
}

namespace {

/// Rows of a checking pragma as problem strings; a pragma that cannot even run (the file
/// is too damaged) is itself a problem.
Status CollectProblems(Database& db, const char* pragma, bool foreign_keys, std::vector<std::string>* problems) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(pragma));
  for (;;) {
    Result<bool> row = stmt.Step();
    if (!row.ok()) {
      if (row.status().code() != StatusCode::kDataLoss) return row.status();
      problems->push_back(row.status().message());
      return Status::Ok();
    }
    if (!*row) return Status::Ok();
    if (foreign_keys) {
      problems->push_back("foreign key violation: table " + stmt.Text(0) + " rowid " + std::to_string(stmt.Int(1)) +
                          " -> " + stmt.Text(2));
    } else if (stmt.Text(0) != "ok") {
      problems->push_back(stmt.Text(0));
    }
  }
}

}  // namespace

Status Archive::CheckIntegrity() {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  std::vector<std::string> problems;
  VLMA_RETURN_IF_ERROR(CollectProblems(db, "PRAGMA integrity_check(20)", false, &problems));
  VLMA_RETURN_IF_ERROR(CollectProblems(db, "PRAGMA foreign_key_check", true, &problems));
  if (problems.empty()) return Status::Ok();
  std::string message = "archive '" + impl_->path.string() + "' failed its integrity check:";
  for (size_t i = 0; i < problems.size() && i < 5; ++i) message += " [" + problems[i] + "]";
  if (problems.size() > 5) message += " and " + std::to_string(problems.size() - 5) + " more";
  return DataLoss(message);
}

}  // namespace vlma
