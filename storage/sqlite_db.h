#pragma once
/// Internal to vlma_storage (never included by a public header): thin RAII wrappers over
/// one sqlite3 connection, its prepared statements and transactions, with SQLite result
/// codes mapped onto vlma Status codes:
///   constraint UNIQUE/PRIMARY KEY -> ALREADY_EXISTS, other constraints -> FAILED_PRECONDITION,
///   BUSY/LOCKED -> UNAVAILABLE, CORRUPT/NOTADB -> DATA_LOSS, FULL -> RESOURCE_EXHAUSTED,
///   CANTOPEN -> NOT_FOUND, anything else -> INTERNAL; messages carry sqlite3_errmsg.
///   A full disk (SQLITE_FULL, or SQLITE_IOERR with errno ENOSPC/EDQUOT) is
///   RESOURCE_EXHAUSTED with a message starting with kDiskFullPrefix (core/status.h).
/// Not thread-safe: the owner (Archive::Impl) serialises every use with its mutex.

#include <sqlite3.h>

#include <cstdint>
#include <filesystem>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "core/status.h"

namespace vlma::storage_internal {

/// Status for a failed sqlite call on `db` (nullptr: code only). `what` says what was done.
Status SqliteError(sqlite3* db, int rc, std::string_view what);

class Statement {
 public:
  Statement() = default;
  Statement(sqlite3* db, sqlite3_stmt* stmt, std::string sql) : db_(db), stmt_(stmt), sql_(std::move(sql)) {}
  Statement(Statement&& other) noexcept;
  Statement& operator=(Statement&& other) noexcept;
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;
  ~Statement();

  /// Parameters are 1-based. Blobs and text are copied by SQLite (SQLITE_TRANSIENT) unless
  /// stated; an empty (non-null) blob binds a zero-length blob, not NULL.
  Statement& Bind(int i, std::int64_t v);
  Statement& Bind(int i, double v);
  Statement& Bind(int i, std::string_view text);
  Statement& BindBlob(int i, std::span<const std::uint8_t> blob);
  Statement& BindNull(int i);
  Statement& Bind(int i, int v) { return Bind(i, static_cast<std::int64_t>(v)); }
  Statement& Bind(int i, bool v) { return Bind(i, static_cast<std::int64_t>(v ? 1 : 0)); }
  Statement& Bind(int i, const char* text) { return Bind(i, std::string_view(text)); }
  Statement& Bind(int i, const std::string& text) { return Bind(i, std::string_view(text)); }

  /// Next row: true = a row is available, false = done. Errors (including an earlier
  /// failed Bind) as Status.
  Result<bool> Step();
  /// Steps to completion (a write); then resets so the statement can be re-bound.
  Status Run();
  /// Resets and clears bindings for the next execution.
  void Reset();

  /// Columns are 0-based; read while Step() returned true.
  std::int64_t Int(int col) const;
  double Double(int col) const;
  std::string Text(int col) const;
  bool IsNull(int col) const;
  /// View into SQLite's memory; valid until the next Step/Reset.
  std::span<const std::uint8_t> BlobView(int col) const;
  std::vector<std::uint8_t> Blob(int col) const;

 private:
  void NoteBindError(int rc, int i);

  sqlite3* db_ = nullptr;
  sqlite3_stmt* stmt_ = nullptr;
  std::string sql_;
  Status bind_error_;
};

class Database {
 public:
  /// Opens (creating when `create`) the file read-write, or read-only when `read_only`.
  static Result<std::unique_ptr<Database>> Open(const std::filesystem::path& path, bool create,
                                                bool read_only = false);
  ~Database();
  Database(const Database&) = delete;
  Database& operator=(const Database&) = delete;

  sqlite3* handle() const { return db_; }
  Result<Statement> Prepare(std::string_view sql);
  /// Runs one or more statements without results (schema, pragmas, BEGIN/COMMIT).
  Status Exec(const std::string& sql);
  /// First column of the first row as an integer (e.g. PRAGMA user_version).
  Result<std::int64_t> QueryInt(std::string_view sql);
  Result<std::string> QueryText(std::string_view sql);
  std::int64_t LastInsertRowId() const;
  int Changes() const;

 private:
  explicit Database(sqlite3* db) : db_(db) {}
  sqlite3* db_ = nullptr;
};

/// RAII transaction: BEGIN IMMEDIATE (write) or DEFERRED (read); ROLLBACK in the
/// destructor unless Commit() succeeded. Not nestable.
class Transaction {
 public:
  enum class Kind { kRead, kWrite };
  static Result<Transaction> Begin(Database& db, Kind kind);
  Transaction(Transaction&& other) noexcept : db_(other.db_) { other.db_ = nullptr; }
  Transaction& operator=(Transaction&&) = delete;
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;
  ~Transaction();

  Status Commit();

 private:
  explicit Transaction(Database* db) : db_(db) {}
  Database* db_ = nullptr;  ///< null once committed or rolled back
};

}  // namespace vlma::storage_internal
