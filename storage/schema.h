#pragma once
/// Internal to vlma_storage: the archive's SQL schema as an ordered list of forward
/// migrations. The schema version lives in PRAGMA user_version (0 = empty file); the
/// archive's PRAGMA application_id is kApplicationId so foreign SQLite files are refused.
/// Adding a version = appending one Migration (never edit a released step).

#include <cstdint>
#include <filesystem>
#include <span>

#include "core/status.h"
#include "storage/sqlite_db.h"

namespace vlma::storage_internal {

inline constexpr std::int32_t kApplicationId = 0x564C4D41;  // "VLMA"

struct Migration {
  int version = 0;               ///< the user_version after this step
  const char* description = "";
  const char* sql = "";          ///< run with sqlite3_exec (several statements)
  /// Optional data step after `sql` (e.g. fill a new column), same transaction.
  Status (*fixup)(Database& db) = nullptr;
  /// The step rebuilds tables (SQLite's "12-step" ALTER procedure): foreign key enforcement
  /// is switched off around the migration transaction (a DROP TABLE would otherwise run the
  /// ON DELETE CASCADE actions) and PRAGMA foreign_key_check must pass before it commits.
  bool rebuilds_tables = false;
};

/// Every step, versions 1, 2, ... in order.
std::span<const Migration> Migrations();
int LatestSchemaVersion();
/// The first version with alignments.support (per-pose support); older files (and archives
/// opened at an older testing_schema_version) neither store nor load it.
constexpr int kPoseSupportSchemaVersion = 6;
/// The first version with change reports (tables change_reports, changes).
constexpr int kChangesSchemaVersion = 7;
/// The first version with alignments.covariance (per-pose 6x6 covariance, blobs.h
/// EncodePoseCovariances); older files neither store nor load it.
constexpr int kPoseCovarianceSchemaVersion = 8;

/// Refuses SQLite files that are not vlma archives (another application id, or tables
/// without ours): FAILED_PRECONDITION. Read-only; run before changing anything (WAL).
Status CheckApplicationId(Database& db, const std::filesystem::path& path);

/// Brings the file to `target_version` (0 = latest): checks the application id, then
/// applies the missing steps in ONE write transaction (all or nothing), re-reading the
/// version inside it so concurrent openers migrate once. FAILED_PRECONDITION naming both
/// versions when the file is newer than this build (or newer than target_version), or
/// when the file is a SQLite database that is not a vlma archive. Leaves PRAGMA
/// foreign_keys ON.
Status MigrateSchema(Database& db, int target_version, const std::filesystem::path& path);

}  // namespace vlma::storage_internal
