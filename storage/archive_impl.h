#pragma once
/// Internal to vlma_storage: Archive's private state, shared by archive.cpp,
/// archive_sessions.cpp, archive_alignment.cpp and archive_jobs.cpp, plus small helpers
/// they all use.

#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <span>
#include <string>

#include "core/status.h"
#include "core/types.h"
#include "storage/archive.h"
#include "storage/sqlite_db.h"

namespace vlma {

struct Archive::Impl {
  std::filesystem::path path;
  ArchiveOptions options;
  std::unique_ptr<storage_internal::Database> db;
  int schema_version = 0;
  /// Guards db and rows_written: every public method holds it for its whole body.
  std::mutex mutex;
  /// Rows written in the current multi-row write (fault injection, testing only).
  std::int64_t rows_written = 0;

  /// Call before each row write of InsertSession / StoreAlignment: INTERNAL once
  /// options.testing_fail_after_rows rows were written (only when that option is >= 0).
  Status CountRow();
};

namespace storage_internal {

/// Unix time, ns (system clock).
TimeNs NowNs();
/// INVALID_ARGUMENT "<field> is not a finite rigid transform" unless IsValidPose.
Status CheckPose(const Pose& T, const std::string& field);
/// INVALID_ARGUMENT naming `field` unless finite.
Status CheckFinite(double v, const std::string& field);
/// The asset of a session, NOT_FOUND "session <id> not found".
Result<std::int64_t> SessionAsset(Database& db, std::int64_t session_id);
/// NOT_FOUND "asset <id> not found" unless it exists.
Status RequireAsset(Database& db, std::int64_t asset_id);

/// What InsertSession, DeleteSession and SetAssetVocabulary check of an asset.
struct AssetState {
  std::int64_t frame_session_id = 0;
  bool has_vocabulary = false;
};
/// NOT_FOUND "asset <id> not found".
Result<AssetState> ReadAssetState(Database& db, std::int64_t asset_id);
/// Vocabulary::fingerprint() of serialized vocabulary bytes; INVALID_ARGUMENT naming `field`
/// when they do not deserialize.
Result<std::uint64_t> VocabularyFingerprint(std::span<const std::uint8_t> bytes, const std::string& field);

}  // namespace storage_internal
}  // namespace vlma
