#include "storage/sqlite_db.h"

#include <cerrno>
#include <utility>

namespace vlma::storage_internal {
namespace {

StatusCode CodeFor(int rc) {
  switch (rc) {
    case SQLITE_CONSTRAINT_UNIQUE:
    case SQLITE_CONSTRAINT_PRIMARYKEY:
      return StatusCode::kAlreadyExists;
    case SQLITE_CANTOPEN:
      return StatusCode::kNotFound;
    default:
      break;
  }
  switch (rc & 0xFF) {
    case SQLITE_CONSTRAINT:
      return StatusCode::kFailedPrecondition;
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
      return StatusCode::kUnavailable;
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
      return StatusCode::kDataLoss;
    case SQLITE_FULL:
      return StatusCode::kResourceExhausted;
    case SQLITE_CANTOPEN:
      return StatusCode::kNotFound;
    default:
      return StatusCode::kInternal;
  }
}

}  // namespace

Status SqliteError(sqlite3* db, int rc, std::string_view what) {
  // A full disk (SQLITE_FULL, or an I/O error whose errno is ENOSPC / EDQUOT) is told
  // apart from other failures: nothing was written, and the same call succeeds once there
  // is space again. The message names no path.
  const int sys = db != nullptr ? sqlite3_system_errno(db) : 0;
  if ((rc & 0xFF) == SQLITE_FULL || ((rc & 0xFF) == SQLITE_IOERR && (sys == ENOSPC || sys == EDQUOT))) {
    return Status(StatusCode::kResourceExhausted,
                  std::string(kDiskFullPrefix) + "the archive database cannot grow (" + std::string(what) + ")");
  }
  std::string message = "sqlite: " + std::string(what) + ": ";
  message += db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
  message += " (code " + std::to_string(rc) + ")";
  return Status(CodeFor(rc), std::move(message));
}

// ---------------------------------------------------------------- Statement

Statement::Statement(Statement&& other) noexcept
    : db_(other.db_), stmt_(std::exchange(other.stmt_, nullptr)), sql_(std::move(other.sql_)),
      bind_error_(std::move(other.bind_error_)) {}

Statement& Statement::operator=(Statement&& other) noexcept {
  if (this != &other) {
    sqlite3_finalize(stmt_);
    db_ = other.db_;
    stmt_ = std::exchange(other.stmt_, nullptr);
    sql_ = std::move(other.sql_);
    bind_error_ = std::move(other.bind_error_);
  }
  return *this;
}

Statement::~Statement() { sqlite3_finalize(stmt_); }

void Statement::NoteBindError(int rc, int i) {
  if (rc != SQLITE_OK && bind_error_.ok()) {
    bind_error_ = SqliteError(db_, rc, "bind parameter " + std::to_string(i) + " of '" + sql_ + "'");
  }
}

Statement& Statement::Bind(int i, std::int64_t v) {
  NoteBindError(sqlite3_bind_int64(stmt_, i, v), i);
  return *this;
}

Statement& Statement::Bind(int i, double v) {
  NoteBindError(sqlite3_bind_double(stmt_, i, v), i);
  return *this;
}

Statement& Statement::Bind(int i, std::string_view text) {
  NoteBindError(sqlite3_bind_text64(stmt_, i, text.data(), text.size(), SQLITE_TRANSIENT, SQLITE_UTF8), i);
  return *this;
}

Statement& Statement::BindBlob(int i, std::span<const std::uint8_t> blob) {
  const int rc = blob.empty() ? sqlite3_bind_zeroblob(stmt_, i, 0)
                              : sqlite3_bind_blob64(stmt_, i, blob.data(), blob.size(), SQLITE_TRANSIENT);
  NoteBindError(rc, i);
  return *this;
}

Statement& Statement::BindNull(int i) {
  NoteBindError(sqlite3_bind_null(stmt_, i), i);
  return *this;
}

Result<bool> Statement::Step() {
  if (!bind_error_.ok()) return bind_error_;
  const int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  return SqliteError(db_, sqlite3_extended_errcode(db_), "statement '" + sql_ + "'");
}

Status Statement::Run() {
  Result<bool> row = Step();
  Reset();
  if (!row.ok()) return row.status();
  return Status::Ok();
}

void Statement::Reset() {
  sqlite3_reset(stmt_);
  sqlite3_clear_bindings(stmt_);
  bind_error_ = Status::Ok();
}

std::int64_t Statement::Int(int col) const { return sqlite3_column_int64(stmt_, col); }
double Statement::Double(int col) const { return sqlite3_column_double(stmt_, col); }
bool Statement::IsNull(int col) const { return sqlite3_column_type(stmt_, col) == SQLITE_NULL; }

std::string Statement::Text(int col) const {
  const unsigned char* text = sqlite3_column_text(stmt_, col);
  const int n = sqlite3_column_bytes(stmt_, col);
  return text == nullptr ? std::string() : std::string(reinterpret_cast<const char*>(text), static_cast<size_t>(n));
}

std::span<const std::uint8_t> Statement::BlobView(int col) const {
  const void* data = sqlite3_column_blob(stmt_, col);
  const int n = sqlite3_column_bytes(stmt_, col);
  if (data == nullptr || n <= 0) return {};
  return {static_cast<const std::uint8_t*>(data), static_cast<size_t>(n)};
}

std::vector<std::uint8_t> Statement::Blob(int col) const {
  const std::span<const std::uint8_t> view = BlobView(col);
  return {view.begin(), view.end()};
}

// ---------------------------------------------------------------- Database

Result<std::unique_ptr<Database>> Database::Open(const std::filesystem::path& path, bool create, bool read_only) {
  sqlite3* db = nullptr;
  const int flags = (read_only ? SQLITE_OPEN_READONLY : SQLITE_OPEN_READWRITE | (create ? SQLITE_OPEN_CREATE : 0)) |
                    SQLITE_OPEN_NOMUTEX;
  const int rc = sqlite3_open_v2(path.c_str(), &db, flags, nullptr);
  if (rc != SQLITE_OK) {
    Status s = SqliteError(db, rc, "cannot open '" + path.string() + "'");
    sqlite3_close(db);
    return s;
  }
  sqlite3_extended_result_codes(db, 1);
  return std::unique_ptr<Database>(new Database(db));
}

Database::~Database() { sqlite3_close(db_); }

Result<Statement> Database::Prepare(std::string_view sql) {
  sqlite3_stmt* stmt = nullptr;
  const int rc = sqlite3_prepare_v2(db_, sql.data(), static_cast<int>(sql.size()), &stmt, nullptr);
  if (rc != SQLITE_OK) return SqliteError(db_, rc, "prepare '" + std::string(sql) + "'");
  return Statement(db_, stmt, std::string(sql));
}

Status Database::Exec(const std::string& sql) {
  char* error = nullptr;
  const int rc = sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error);
  if (rc == SQLITE_OK) return Status::Ok();
  std::string message = error != nullptr ? error : sqlite3_errstr(rc);
  sqlite3_free(error);
  return Status(SqliteError(db_, sqlite3_extended_errcode(db_), "").code(),
                "sqlite: '" + sql.substr(0, 80) + "': " + message);
}

Result<std::int64_t> Database::QueryInt(std::string_view sql) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, Prepare(sql));
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return Internal("sqlite: '" + std::string(sql) + "' returned no row");
  return stmt.Int(0);
}

Result<std::string> Database::QueryText(std::string_view sql) {
  VLMA_ASSIGN_OR_RETURN(Statement stmt, Prepare(sql));
  VLMA_ASSIGN_OR_RETURN(const bool row, stmt.Step());
  if (!row) return Internal("sqlite: '" + std::string(sql) + "' returned no row");
  return stmt.Text(0);
}

std::int64_t Database::LastInsertRowId() const { return sqlite3_last_insert_rowid(db_); }
int Database::Changes() const { return sqlite3_changes(db_); }

// ---------------------------------------------------------------- Transaction

Result<Transaction> Transaction::Begin(Database& db, Kind kind) {
  VLMA_RETURN_IF_ERROR(db.Exec(kind == Kind::kWrite ? "BEGIN IMMEDIATE" : "BEGIN DEFERRED"));
  return Transaction(&db);
}

Transaction::~Transaction() {
  if (db_ != nullptr && !sqlite3_get_autocommit(db_->handle())) {
    (void)db_->Exec("ROLLBACK");
  }
}

Status Transaction::Commit() {
  if (db_ == nullptr) return Internal("sqlite: commit of a finished transaction");
  Status s = db_->Exec("COMMIT");
  if (s.ok()) db_ = nullptr;  // on failure the destructor rolls back
  return s;
}

}  // namespace vlma::storage_internal
