// Archive: the server's job queue records and resumable-upload records.

#include <cctype>
#include <cmath>
#include <limits>
#include <utility>

#include "storage/archive.h"
#include "storage/archive_impl.h"

namespace vlma {

using storage_internal::Database;
using storage_internal::NowNs;
using storage_internal::SessionAsset;
using storage_internal::Statement;
using storage_internal::Transaction;

namespace {

constexpr const char* kJobColumns =
    "SELECT id, kind, session_id, params, state, stage, percent, message, created_at, started_at, finished_at "
    "FROM jobs ";

Result<JobRecord> ReadJob(const Statement& s) {
  JobRecord j;
  j.id = s.Int(0);
  j.kind = s.Text(1);
  j.session_id = s.Int(2);
  j.params = s.Text(3);
  const std::int64_t state = s.Int(4);
  if (state < 0 || state > static_cast<std::int64_t>(JobState::kInterrupted)) {
    return DataLoss("job " + std::to_string(j.id) + ": unknown state " + std::to_string(state));
  }
  j.state = static_cast<JobState>(state);
  j.stage = s.Text(5);
  j.percent = s.Double(6);
  j.message = s.Text(7);
  j.created_at = s.Int(8);
  j.started_at = s.Int(9);
  j.finished_at = s.Int(10);
  return j;
}

Result<JobState> ReadJobState(Database& db, std::int64_t job_id) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("SELECT state FROM jobs WHERE id = ?"));
  stmt.Bind(1, job_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("job " + std::to_string(job_id) + " not found");
  const std::int64_t state = stmt.Int(0);
  if (state < 0 || state > static_cast<std::int64_t>(JobState::kInterrupted)) {
    return DataLoss("job " + std::to_string(job_id) + ": unknown state " + std::to_string(state));
  }
  return static_cast<JobState>(state);
}

Status WrongJobState(std::int64_t job_id, JobState state, const std::string& action) {
  return FailedPrecondition("job " + std::to_string(job_id) + " is " + JobStateName(state) + ", cannot " + action);
}

/// Runs `update` (an UPDATE with its parameters bound by `bind`) inside a write transaction
/// after `allowed(state)` accepted the job's current state.
template <class Allowed, class Bind>
Status TransitionJob(Database& db, std::int64_t job_id, const std::string& action, Allowed allowed, const char* update,
                     Bind bind) {
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_ASSIGN_OR_RETURN(const JobState state, ReadJobState(db, job_id));
  if (!allowed(state)) return WrongJobState(job_id, state, action);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(update));
  bind(stmt);
  VLMA_RETURN_IF_ERROR(stmt.Run());
  return tx.Commit();
}

constexpr const char* kUploadColumns =
    "SELECT id, asset_name, total_bytes, sha256, received_bytes, created_at, state FROM uploads ";

Result<UploadRecord> ReadUpload(const Statement& s) {
  UploadRecord u;
  u.id = s.Text(0);
  u.asset_name = s.Text(1);
  u.total_bytes = static_cast<std::uint64_t>(s.Int(2));
  u.sha256_hex = s.Text(3);
  u.received_bytes = static_cast<std::uint64_t>(s.Int(4));
  u.created_at = s.Int(5);
  const std::int64_t state = s.Int(6);
  if (state < 0 || state > static_cast<std::int64_t>(UploadState::kAborted)) {
    return DataLoss("upload '" + u.id + "': unknown state " + std::to_string(state));
  }
  u.state = static_cast<UploadState>(state);
  return u;
}

Result<UploadRecord> QueryUpload(Database& db, const std::string& upload_id) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare(std::string(kUploadColumns) + "WHERE id = ?"));
  stmt.Bind(1, upload_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("upload '" + upload_id + "' not found");
  return ReadUpload(stmt);
}

/// 64 hex digits, returned lower case.
Result<std::string> NormalisedSha256(const std::string& hex) {
  if (hex.size() != 64) {
    return InvalidArgument("UploadRecord.sha256_hex must have 64 hex digits, got " + std::to_string(hex.size()));
  }
  std::string out = hex;
  for (char& c : out) {
    if (!std::isxdigit(static_cast<unsigned char>(c))) {
      return InvalidArgument("UploadRecord.sha256_hex has a non-hex character");
    }
    c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  }
  return out;
}

constexpr std::uint64_t kMaxBytes = static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());

}  // namespace

// ---------------------------------------------------------------- jobs

Result<std::int64_t> Archive::CreateJob(const std::string& kind, std::int64_t session_id, const std::string& params) {
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(kind, "job kind"));
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_RETURN_IF_ERROR(SessionAsset(db, session_id).status());
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("INSERT INTO jobs (kind, session_id, params, state, created_at) "
                                                   "VALUES (?,?,?,?,?)"));
  stmt.Bind(1, kind).Bind(2, session_id).Bind(3, params).Bind(4, static_cast<int>(JobState::kQueued)).Bind(5, NowNs());
  VLMA_RETURN_IF_ERROR(stmt.Run());
  const std::int64_t id = db.LastInsertRowId();
  VLMA_RETURN_IF_ERROR(tx.Commit());
  return id;
}

Result<JobRecord> Archive::GetJob(std::int64_t job_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(std::string(kJobColumns) + "WHERE id = ?"));
  stmt.Bind(1, job_id);
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return NotFound("job " + std::to_string(job_id) + " not found");
  return ReadJob(stmt);
}

Result<std::vector<JobRecord>> Archive::ListJobs(const JobFilter& filter) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  // NULL parameters disable a condition.
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(std::string(kJobColumns) +
                                                           "WHERE (?1 IS NULL OR state = ?1) AND "
                                                           "(?2 IS NULL OR session_id = ?2) ORDER BY id"));
  if (filter.state) {
    stmt.Bind(1, static_cast<int>(*filter.state));
  } else {
    stmt.BindNull(1);
  }
  if (filter.session_id) {
    stmt.Bind(2, *filter.session_id);
  } else {
    stmt.BindNull(2);
  }
  std::vector<JobRecord> out;
  while (true) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return out;
    VLMA_ASSIGN_OR_RETURN(JobRecord j, ReadJob(stmt));
    out.push_back(std::move(j));
  }
}

Status Archive::StartJob(std::int64_t job_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return TransitionJob(
      *impl_->db, job_id, "start it", [](JobState s) { return s == JobState::kQueued; },
      "UPDATE jobs SET state = ?, started_at = ? WHERE id = ?",
      [&](Statement& s) { s.Bind(1, static_cast<int>(JobState::kRunning)).Bind(2, NowNs()).Bind(3, job_id); });
}

Status Archive::UpdateJobProgress(std::int64_t job_id, const std::string& stage, double percent) {
  if (!(percent >= 0.0 && percent <= 100.0)) {
    return InvalidArgument("job progress percent must be in [0, 100], got " + std::to_string(percent));
  }
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return TransitionJob(
      *impl_->db, job_id, "report progress", [](JobState s) { return s == JobState::kRunning; },
      "UPDATE jobs SET stage = ?, percent = ? WHERE id = ?",
      [&](Statement& s) { s.Bind(1, stage).Bind(2, percent).Bind(3, job_id); });
}

Status Archive::FinishJob(std::int64_t job_id, JobState state, const std::string& message) {
  if (state != JobState::kSucceeded && state != JobState::kFailed && state != JobState::kCancelled) {
    return InvalidArgument(std::string("FinishJob state must be succeeded, failed or cancelled, got ") +
                           JobStateName(state));
  }
  std::lock_guard<std::mutex> lock(impl_->mutex);
  const auto allowed = [state](JobState s) {
    return s == JobState::kRunning || (s == JobState::kQueued && state == JobState::kCancelled);
  };
  return TransitionJob(
      *impl_->db, job_id, std::string("make it ") + JobStateName(state), allowed,
      "UPDATE jobs SET state = ?, message = ?, finished_at = ?, percent = CASE WHEN ? THEN 100 ELSE percent END "
      "WHERE id = ?",
      [&](Statement& s) {
        s.Bind(1, static_cast<int>(state)).Bind(2, message).Bind(3, NowNs());
        s.Bind(4, state == JobState::kSucceeded).Bind(5, job_id);
      });
}

Status Archive::RequeueJob(std::int64_t job_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  const auto allowed = [](JobState s) {
    return s == JobState::kInterrupted || s == JobState::kFailed || s == JobState::kCancelled;
  };
  return TransitionJob(
      *impl_->db, job_id, "requeue it", allowed,
      "UPDATE jobs SET state = ?, stage = '', percent = 0, message = '', started_at = 0, finished_at = 0 "
      "WHERE id = ?",
      [&](Statement& s) { s.Bind(1, static_cast<int>(JobState::kQueued)).Bind(2, job_id); });
}

Result<size_t> Archive::MarkRunningJobsInterrupted() {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        db.Prepare("UPDATE jobs SET state = ?, finished_at = ?, "
                                   "message = 'interrupted: the server stopped while the job was running' "
                                   "WHERE state = ?"));
  stmt.Bind(1, static_cast<int>(JobState::kInterrupted)).Bind(2, NowNs()).Bind(3, static_cast<int>(JobState::kRunning));
  VLMA_RETURN_IF_ERROR(stmt.Run());
  return static_cast<size_t>(db.Changes());
}

// ---------------------------------------------------------------- uploads

Status Archive::CreateUpload(const UploadRecord& upload) {
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(upload.id, "UploadRecord.id"));
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(upload.asset_name, "UploadRecord.asset_name"));
  if (upload.total_bytes > kMaxBytes) return InvalidArgument("UploadRecord.total_bytes exceeds 2^63 - 1");
  VLMA_ASSIGN_OR_RETURN(const std::string sha256, NormalisedSha256(upload.sha256_hex));
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt,
                        impl_->db->Prepare("INSERT INTO uploads (id, asset_name, total_bytes, sha256, received_bytes, "
                                           "created_at, state) VALUES (?,?,?,?,0,?,?)"));
  stmt.Bind(1, upload.id).Bind(2, upload.asset_name).Bind(3, static_cast<std::int64_t>(upload.total_bytes));
  stmt.Bind(4, sha256).Bind(5, NowNs()).Bind(6, static_cast<int>(UploadState::kOpen));
  Status s = stmt.Run();
  if (s.code() == StatusCode::kAlreadyExists) return AlreadyExists("upload '" + upload.id + "' already exists");
  return s;
}

Result<UploadRecord> Archive::GetUpload(const std::string& upload_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return QueryUpload(*impl_->db, upload_id);
}

Result<std::vector<UploadRecord>> Archive::ListUploads(std::optional<UploadState> state) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  VLMA_ASSIGN_OR_RETURN(Statement stmt, impl_->db->Prepare(std::string(kUploadColumns) +
                                                           "WHERE (?1 IS NULL OR state = ?1) ORDER BY created_at, id"));
  if (state) {
    stmt.Bind(1, static_cast<int>(*state));
  } else {
    stmt.BindNull(1);
  }
  std::vector<UploadRecord> out;
  while (true) {
    VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
    if (!row) return out;
    VLMA_ASSIGN_OR_RETURN(UploadRecord u, ReadUpload(stmt));
    out.push_back(std::move(u));
  }
}

Status Archive::UpdateUploadReceived(const std::string& upload_id, std::uint64_t received_bytes) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_ASSIGN_OR_RETURN(const UploadRecord u, QueryUpload(db, upload_id));
  if (u.state != UploadState::kOpen) {
    return FailedPrecondition("upload '" + upload_id + "' is " + UploadStateName(u.state) + ", not open");
  }
  if (received_bytes > u.total_bytes) {
    return InvalidArgument("upload '" + upload_id + "': received_bytes " + std::to_string(received_bytes) +
                           " exceeds the declared total " + std::to_string(u.total_bytes));
  }
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("UPDATE uploads SET received_bytes = ? WHERE id = ?"));
  VLMA_RETURN_IF_ERROR(stmt.Bind(1, static_cast<std::int64_t>(received_bytes)).Bind(2, upload_id).Run());
  return tx.Commit();
}

Status Archive::SetUploadState(const std::string& upload_id, UploadState state) {
  if (state == UploadState::kOpen) return InvalidArgument("SetUploadState: an upload cannot be reopened");
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Database& db = *impl_->db;
  VLMA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db, Transaction::Kind::kWrite));
  VLMA_ASSIGN_OR_RETURN(const UploadRecord u, QueryUpload(db, upload_id));
  if (u.state != UploadState::kOpen) {
    return FailedPrecondition("upload '" + upload_id + "' is already " + UploadStateName(u.state));
  }
  if (state == UploadState::kCommitted && u.received_bytes != u.total_bytes) {
    return FailedPrecondition("upload '" + upload_id + "' cannot be committed: " + std::to_string(u.received_bytes) +
                              " of " + std::to_string(u.total_bytes) + " bytes received");
  }
  VLMA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("UPDATE uploads SET state = ? WHERE id = ?"));
  VLMA_RETURN_IF_ERROR(stmt.Bind(1, static_cast<int>(state)).Bind(2, upload_id).Run());
  return tx.Commit();
}

}  // namespace vlma
