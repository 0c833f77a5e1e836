#pragma once
/// Resumable, checksummed session uploads (proto "Uploads") and their ingestion.
///
/// Files under options.data_dir:
///   uploads/<id>.part   the bytes received so far (appended in order, fsync'ed at commit,
///                       removed once the upload is committed, failed or expired)
///   uploads/<id>.pb     the upload's header and outcome (a serialized vlma.v1.Upload:
///                       session name, state detail, message, session id), written
///                       atomically; the archive's upload row (storage/archive.h) is the
///                       authority for received bytes and open/committed/aborted
///   staging/<id>/       the unpacked tar while CommitUpload runs (always removed after)
/// Ids: int64 > 0 (the archive row's id is its decimal text), never reused.
///
/// States: RECEIVING (archive open) -> COMMITTING (in memory; also in the .pb while a commit
/// runs) -> COMMITTED (archive committed) | FAILED (archive aborted: checksum mismatch,
/// bad tar, invalid session, name clash...) | EXPIRED (archive aborted: idle longer than
/// options.expiry). A commit that fails for a transient reason (UNAVAILABLE, INTERNAL)
/// returns to RECEIVING so it can be retried.
///
/// Commit = size check, fsync, SHA-256, tar extraction (server/tar.h, session layout only),
/// LoadSession (every problem in the message), PrepareSession (server/ingest.h; the asset's
/// vocabulary when it has one; the first session of an asset defines its frame) and
/// Archive::InsertSession: the session becomes visible only at that transaction's commit.
/// Commits of one asset are serialised (the first session defines vocabulary and frame).
///
/// Full disk: a chunk that cannot be written, or a commit that runs out of space (staging,
/// archive), is RESOURCE_EXHAUSTED "disk full: ..." (no server paths) and leaves the upload
/// RECEIVING with every byte it had, so the client retries later; nothing is deleted.
/// BeginUpload reserves: it refuses (RESOURCE_EXHAUSTED naming the limit) when the staging
/// quotas or the free space (see UploadOptions) cannot take the whole upload.
///
/// Restart: Open() aborts nothing that is still valid: open uploads keep their bytes
/// (received is clamped to the file size), a commit interrupted by a crash returns to
/// RECEIVING, or to COMMITTED if its session had been inserted; staging/ is emptied.
///
/// Thread safety: every method may be called concurrently; calls on one upload are
/// serialised (a chunk arriving while that upload commits is FAILED_PRECONDITION).
/// Ownership: the Archive is the caller's and must outlive the manager.

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>

#include "core/status.h"
#include "io/session.h"
#include "server/ingest.h"
#include "server/tar.h"
#include "storage/archive.h"
#include "vlma/v1/vlma.pb.h"

namespace vlma::server {

struct UploadOptions {
  std::filesystem::path data_dir;                    ///< required; uploads/ and staging/ live here
  std::uint64_t max_upload_bytes = 8ull << 30;       ///< total_bytes limit, bytes
  std::uint64_t max_chunk_bytes = 4ull << 20;        ///< per chunk, bytes
  std::chrono::seconds expiry{24 * 3600};            ///< RECEIVING uploads idle this long expire
  /// Staging quotas: the total_bytes of every RECEIVING / COMMITTING upload together, of
  /// all assets and of one asset (BeginUpload beyond them is RESOURCE_EXHAUSTED).
  std::uint64_t max_staging_bytes = 64ull << 30;
  std::uint64_t max_staging_bytes_per_asset = 32ull << 30;
  /// BeginUpload needs, on the data volume, 2 x the bytes still to come of every open upload
  /// (the tar, then its unpacked copy at commit) plus this much, bytes.
  std::uint64_t min_free_bytes = 1ull << 30;
  /// fdatasync each chunk before recording its bytes as received (received_bytes never
  /// counts bytes a power cut can lose).
  bool durable_chunks = true;
  /// TESTING ONLY. > 0: chunk writes fail as on a full disk once this many bytes were
  /// written (as ENOSPC would, after part of a chunk).
  std::uint64_t testing_fail_writes_after_bytes = 0;
  /// TESTING ONLY. > 0: the free space BeginUpload sees, bytes (instead of statvfs).
  std::uint64_t testing_free_bytes = 0;
  TarReadOptions tar;                                ///< extraction limits (policy forced to the session layout)
  SessionLoadOptions load;                           ///< LoadSession checks
  IngestOptions ingest;                              ///< PrepareSession
  Status Validate() const;
};

class UploadManager {
 public:
  /// Creates the directories, reconciles uploads left by an earlier run (see above).
  static Result<std::unique_ptr<UploadManager>> Open(Archive* archive, UploadOptions options);
  ~UploadManager();
  UploadManager(const UploadManager&) = delete;
  UploadManager& operator=(const UploadManager&) = delete;

  /// New upload, or the RECEIVING one with the same header (asset, session name, size,
  /// SHA-256). NOT_FOUND unknown asset; ALREADY_EXISTS session name taken, or an open upload
  /// of that name with another size / SHA-256; INVALID_ARGUMENT bad names / size <= 0 / bad
  /// SHA-256; RESOURCE_EXHAUSTED above max_upload_bytes, the staging quotas or free space.
  Result<v1::Upload> Begin(const v1::BeginUploadRequest& request);

  /// Appends `data` (offset semantics of UploadChunkRequest). Returns received_bytes.
  /// INVALID_ARGUMENT missing crc / empty data / negative offset; RESOURCE_EXHAUSTED
  /// chunk > max_chunk_bytes; DATA_LOSS crc mismatch (nothing stored); OUT_OF_RANGE offset
  /// above received_bytes or data past total_bytes (both named); FAILED_PRECONDITION when
  /// the upload is not RECEIVING; NOT_FOUND unknown id.
  Result<std::int64_t> Chunk(std::int64_t upload_id, std::int64_t offset, std::string_view data,
                             std::optional<std::uint32_t> crc32);

  Result<v1::Upload> Get(std::int64_t upload_id);

  /// Verifies, unpacks and ingests (see above). Returns the upload (COMMITTED, session_id
  /// set). FAILED_PRECONDITION unless RECEIVING with every byte received; DATA_LOSS
  /// checksum mismatch; INVALID_ARGUMENT bad tar / invalid session; NOT_FOUND asset gone;
  /// ALREADY_EXISTS session name taken meanwhile.
  Result<v1::Upload> Commit(std::int64_t upload_id);

  /// Expires RECEIVING uploads idle longer than options.expiry; returns how many. Called by
  /// Begin; may be called periodically.
  size_t ExpireIdle();

  /// Uploads RECEIVING / COMMITTING now (for metrics).
  size_t OpenCount();

  const UploadOptions& options() const { return options_; }

  struct Entry;  ///< per-upload state (defined in uploads.cpp)

 private:
  UploadManager(Archive* archive, UploadOptions options);
  Status Reconcile();
  Result<std::shared_ptr<Entry>> Find(std::int64_t upload_id);
  Result<v1::Upload> Describe(std::int64_t upload_id, Entry& entry);
  Status Ingest(std::int64_t upload_id, Entry& entry, std::int64_t* session_id);
  Status FailCommit(std::int64_t upload_id, Entry& entry, const Status& error);
  std::filesystem::path PartPath(std::int64_t id) const;
  std::filesystem::path MetaPath(std::int64_t id) const;
  std::filesystem::path StagingPath(std::int64_t id) const;
  std::shared_ptr<std::mutex> AssetLock(const std::string& asset);

  Archive* archive_;
  UploadOptions options_;
  std::mutex mu_;  ///< guards the maps and next_id_
  std::map<std::int64_t, std::shared_ptr<Entry>> entries_;
  std::map<std::string, std::shared_ptr<std::mutex>> asset_locks_;
  std::int64_t next_id_ = 1;
  std::uint64_t write_budget_ = 0;  ///< testing_fail_writes_after_bytes left (guarded by mu_)
};

/// CRC-32 (IEEE, zlib's crc32) / SHA-256 (lower-case hex) helpers.
std::uint32_t Crc32(std::string_view data);
/// SHA-256 of a whole file, lower-case hex. NOT_FOUND / INTERNAL on read errors.
Result<std::string> Sha256File(const std::filesystem::path& path);
std::string Sha256Hex(std::string_view data);

}  // namespace vlma::server
