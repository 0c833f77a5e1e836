#include "server/uploads.h"

#include <openssl/evp.h>
#include <zlib.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <fstream>
#include <system_error>
#include <vector>

#include "server/convert.h"
#include "server/files.h"

namespace vlma::server {

namespace fs = std::filesystem;
using Clock = std::chrono::system_clock;

/// Per-upload state. `mu` serialises chunks and the commit of one upload; `meta_mu` guards
/// `meta` and `last_activity` (held only briefly, so GetUpload never waits for a commit).
struct UploadManager::Entry {
  std::mutex mu;
  std::atomic<bool> committing{false};
  std::mutex meta_mu;
  v1::Upload meta;  ///< sidecar: header + state detail (state RECEIVING/COMMITTING/...)
  Clock::time_point last_activity;
};

namespace {

std::int64_t NowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch()).count();
}

std::string Id(std::int64_t id) { return std::to_string(id); }
std::string Name(std::int64_t id) { return "upload " + Id(id); }

Result<std::string> NormalisedSha256(const std::string& hex) {
  if (hex.size() != 64) {
    return InvalidArgument("sha256 must be 64 hex digits, got " + std::to_string(hex.size()) + " characters");
  }
  std::string out = hex;
  for (char& c : out) {
    if (!std::isxdigit(static_cast<unsigned char>(c))) return InvalidArgument("sha256 has a non-hex character");
    c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  }
  return out;
}

const char* StateText(v1::UploadState s) {
  switch (s) {
    case v1::UPLOAD_STATE_RECEIVING: return "receiving";
    case v1::UPLOAD_STATE_COMMITTING: return "committing";
    case v1::UPLOAD_STATE_COMMITTED: return "committed";
    case v1::UPLOAD_STATE_FAILED: return "failed";
    case v1::UPLOAD_STATE_EXPIRED: return "expired";
    default: return "in an unknown state";
  }
}

/// Commit errors that leave the upload RECEIVING (retry possible) instead of FAILED: the
/// server's own trouble, and a full disk.
bool IsTransient(const Status& s) {
  return s.code() == StatusCode::kUnavailable || s.code() == StatusCode::kInternal || IsDiskFull(s);
}

std::string GiB(std::uint64_t bytes) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.2f GiB", static_cast<double>(bytes) / (1ull << 30));
  return buf;
}

void RemoveQuietly(const fs::path& p) {
  std::error_code ec;
  fs::remove_all(p, ec);
}

/// Id of the asset's session named `name`, 0 when there is none.
std::int64_t FindSessionId(Archive& archive, const std::string& asset_name, const std::string& name) {
  auto asset = archive.FindAsset(asset_name);
  if (!asset.ok()) return 0;
  auto sessions = archive.ListSessions(asset->id);
  if (!sessions.ok()) return 0;
  for (const auto& s : *sessions) {
    if (s.name == name) return s.id;
  }
  return 0;
}

/// Removes a directory tree when it goes out of scope.
struct RemoveOnExit {
  fs::path path;
  ~RemoveOnExit() { RemoveQuietly(path); }
};

}  // namespace

// ---------------------------------------------------------------- checksums

std::uint32_t Crc32(std::string_view data) {
  uLong crc = crc32(0L, Z_NULL, 0);
  while (!data.empty()) {
    const auto n = static_cast<uInt>(std::min<size_t>(data.size(), 1u << 30));
    crc = crc32(crc, reinterpret_cast<const Bytef*>(data.data()), n);
    data.remove_prefix(n);
  }
  return static_cast<std::uint32_t>(crc);
}

namespace {

std::string Hex(const unsigned char* d, unsigned n) {
  static const char* kDigits = "0123456789abcdef";
  std::string out;
  for (unsigned i = 0; i < n; ++i) {
    out += kDigits[d[i] >> 4];
    out += kDigits[d[i] & 15];
  }
  return out;
}

/// EVP digest context freed on scope exit.
struct Md {
  EVP_MD_CTX* ctx = EVP_MD_CTX_new();
  ~Md() { EVP_MD_CTX_free(ctx); }
};

}  // namespace

std::string Sha256Hex(std::string_view data) {
  Md md;
  unsigned char out[EVP_MAX_MD_SIZE];
  unsigned n = 0;
  EVP_DigestInit_ex(md.ctx, EVP_sha256(), nullptr);
  EVP_DigestUpdate(md.ctx, data.data(), data.size());
  EVP_DigestFinal_ex(md.ctx, out, &n);
  return Hex(out, n);
}

Result<std::string> Sha256File(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open " + path.string());
  Md md;
  if (!md.ctx || EVP_DigestInit_ex(md.ctx, EVP_sha256(), nullptr) != 1) return Internal("SHA-256 init failed");
  std::vector<char> buf(1 << 20);
  while (in) {
    in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    const auto got = in.gcount();
    if (got > 0) EVP_DigestUpdate(md.ctx, buf.data(), static_cast<size_t>(got));
  }
  if (in.bad()) return Internal("cannot read " + path.string());
  unsigned char out[EVP_MAX_MD_SIZE];
  unsigned n = 0;
  EVP_DigestFinal_ex(md.ctx, out, &n);
  return Hex(out, n);
}

// ---------------------------------------------------------------- options, set-up

Status UploadOptions::Validate() const {
  if (data_dir.empty()) return InvalidArgument("UploadOptions.data_dir is required");
  if (max_upload_bytes == 0 || max_upload_bytes > (1ull << 62)) {
    return InvalidArgument("UploadOptions.max_upload_bytes must be in [1, 2^62]");
  }
  if (max_chunk_bytes == 0 || max_chunk_bytes > (256ull << 20)) {
    return InvalidArgument("UploadOptions.max_chunk_bytes must be in [1, 256 MiB]");
  }
  if (expiry.count() <= 0) return InvalidArgument("UploadOptions.expiry must be > 0");
  if (max_staging_bytes == 0) return InvalidArgument("UploadOptions.max_staging_bytes must be > 0");
  if (max_staging_bytes_per_asset == 0) return InvalidArgument("UploadOptions.max_staging_bytes_per_asset must be > 0");
  VLMA_RETURN_IF_ERROR(tar.Validate().WithContext("UploadOptions.tar"));
  return ingest.Validate().WithContext("UploadOptions.ingest");
}

UploadManager::UploadManager(Archive* archive, UploadOptions options) : archive_(archive), options_(std::move(options)) {
  options_.tar.policy = SessionLayoutPolicy;
  write_budget_ = options_.testing_fail_writes_after_bytes;
}
UploadManager::~UploadManager() = default;

fs::path UploadManager::PartPath(std::int64_t id) const { return options_.data_dir / "uploads" / (Id(id) + ".part"); }
fs::path UploadManager::MetaPath(std::int64_t id) const { return options_.data_dir / "uploads" / (Id(id) + ".pb"); }
fs::path UploadManager::StagingPath(std::int64_t id) const { return options_.data_dir / "staging" / Id(id); }

namespace {

Status WriteMeta(const fs::path& path, const v1::Upload& meta) {
  std::string bytes;
  if (!meta.SerializeToString(&bytes)) return Internal("cannot serialize the upload record");
  return WriteFileAtomic(path, bytes);
}

/// Saves entry.meta after `change` (under meta_mu).
template <class F>
Status UpdateMeta(UploadManager::Entry& e, const fs::path& path, F change) {
  v1::Upload copy;
  {
    std::lock_guard lock(e.meta_mu);
    change(e.meta);
    copy = e.meta;
  }
  return WriteMeta(path, copy);
}

}  // namespace

Result<std::unique_ptr<UploadManager>> UploadManager::Open(Archive* archive, UploadOptions options) {
  if (!archive) return InvalidArgument("UploadManager needs an archive");
  VLMA_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<UploadManager> m(new UploadManager(archive, std::move(options)));
  std::error_code ec;
  for (const char* sub : {"uploads", "staging"}) {
    fs::create_directories(m->options_.data_dir / sub, ec);
    if (ec) return Internal("cannot create " + (m->options_.data_dir / sub).string() + ": " + ec.message());
  }
  VLMA_RETURN_IF_ERROR(m->Reconcile());
  return m;
}

Status UploadManager::Reconcile() {
  // Staging dirs belong to commits that cannot be running any more.
  std::error_code ec;
  for (const auto& d : fs::directory_iterator(options_.data_dir / "staging", ec)) RemoveQuietly(d.path());
  VLMA_ASSIGN_OR_RETURN(const std::vector<UploadRecord> rows, archive_->ListUploads());
  for (const UploadRecord& row : rows) {
    char* end = nullptr;
    const long long id = std::strtoll(row.id.c_str(), &end, 10);
    if (!end || *end != '\0' || id <= 0) continue;  // not one of ours
    next_id_ = std::max<std::int64_t>(next_id_, id + 1);
    auto e = std::make_shared<Entry>();
    auto stored = ReadWholeFile(MetaPath(id));
    if (!stored.ok() || !e->meta.ParseFromString(*stored)) {
      e->meta.set_upload_id(id);
      e->meta.set_asset(row.asset_name);
      e->meta.set_total_bytes(static_cast<std::int64_t>(row.total_bytes));
      e->meta.set_sha256(row.sha256_hex);
      *e->meta.mutable_create_time() = TimestampFromNs(row.created_at);
      e->meta.set_state(v1::UPLOAD_STATE_RECEIVING);
      if (row.state == UploadState::kOpen) {  // no session name: it can never be committed
        (void)archive_->SetUploadState(row.id, UploadState::kAborted);
        e->meta.set_state(v1::UPLOAD_STATE_FAILED);
        e->meta.set_message("the upload's header file was lost; begin a new upload");
        (void)WriteMeta(MetaPath(id), e->meta);
      }
    }
    const fs::path part = PartPath(id);
    e->last_activity = Clock::time_point(std::chrono::nanoseconds(row.created_at));
    if (row.state == UploadState::kOpen && e->meta.state() != v1::UPLOAD_STATE_FAILED) {
      const auto size = fs::file_size(part, ec);
      const std::uint64_t have = ec ? 0 : size;
      if (ec) (void)WriteAt(part, 0, {});  // recreate an empty file
      if (have < row.received_bytes) VLMA_RETURN_IF_ERROR(archive_->UpdateUploadReceived(row.id, have));
      if (!ec) {
        const auto mtime = std::chrono::file_clock::to_sys(fs::last_write_time(part, ec));
        if (!ec) e->last_activity = std::max(e->last_activity, std::chrono::time_point_cast<Clock::duration>(mtime));
      }
      if (e->meta.state() == v1::UPLOAD_STATE_COMMITTING) {
        // A commit was cut short: did its InsertSession commit?
        const std::int64_t session_id = FindSessionId(*archive_, row.asset_name, e->meta.session_name());
        if (session_id != 0 && archive_->SetUploadState(row.id, UploadState::kCommitted).ok()) {
          e->meta.set_state(v1::UPLOAD_STATE_COMMITTED);
          e->meta.set_session_id(session_id);
          RemoveQuietly(part);
        } else {
          e->meta.set_state(v1::UPLOAD_STATE_RECEIVING);
        }
        (void)WriteMeta(MetaPath(id), e->meta);
      }
    } else {
      RemoveQuietly(part);
      if (row.state == UploadState::kCommitted && e->meta.state() != v1::UPLOAD_STATE_COMMITTED) {
        // Committed in the archive, cut short before the .pb said so: find its session.
        e->meta.set_state(v1::UPLOAD_STATE_COMMITTED);
        e->meta.set_session_id(FindSessionId(*archive_, row.asset_name, e->meta.session_name()));
        (void)WriteMeta(MetaPath(id), e->meta);
      }
      if (row.state == UploadState::kAborted && e->meta.state() != v1::UPLOAD_STATE_EXPIRED) {
        e->meta.set_state(v1::UPLOAD_STATE_FAILED);
      }
    }
    entries_[id] = std::move(e);
  }
  return Status::Ok();
}

std::shared_ptr<std::mutex> UploadManager::AssetLock(const std::string& asset) {
  std::lock_guard lock(mu_);
  auto& m = asset_locks_[asset];
  if (!m) m = std::make_shared<std::mutex>();
  return m;
}

Result<std::shared_ptr<UploadManager::Entry>> UploadManager::Find(std::int64_t upload_id) {
  std::lock_guard lock(mu_);
  auto it = entries_.find(upload_id);
  if (it == entries_.end()) return NotFound(Name(upload_id) + " not found");
  return it->second;
}

Result<v1::Upload> UploadManager::Describe(std::int64_t upload_id, Entry& entry) {
  VLMA_ASSIGN_OR_RETURN(const UploadRecord row, archive_->GetUpload(Id(upload_id)));
  v1::Upload u;
  Clock::time_point last;
  {
    std::lock_guard lock(entry.meta_mu);
    u = entry.meta;
    last = entry.last_activity;
  }
  u.set_upload_id(upload_id);
  u.set_received_bytes(static_cast<std::int64_t>(row.received_bytes));
  u.set_max_chunk_bytes(static_cast<std::int64_t>(options_.max_chunk_bytes));
  switch (row.state) {
    case UploadState::kOpen:
      u.set_state(entry.committing ? v1::UPLOAD_STATE_COMMITTING : v1::UPLOAD_STATE_RECEIVING);
      *u.mutable_expire_time() = TimestampFromNs(
          std::chrono::duration_cast<std::chrono::nanoseconds>((last + options_.expiry).time_since_epoch()).count());
      break;
    case UploadState::kCommitted:
      u.set_state(v1::UPLOAD_STATE_COMMITTED);
      u.clear_expire_time();
      break;
    case UploadState::kAborted:
      if (u.state() != v1::UPLOAD_STATE_EXPIRED) u.set_state(v1::UPLOAD_STATE_FAILED);
      u.clear_expire_time();
      break;
  }
  return u;
}

// ---------------------------------------------------------------- begin

Result<v1::Upload> UploadManager::Begin(const v1::BeginUploadRequest& r) {
  if (r.asset().empty()) return InvalidArgument("asset is required");
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(r.asset(), "asset"));
  if (r.session_name().empty()) return InvalidArgument("session_name is required");
  VLMA_RETURN_IF_ERROR(ValidateArchiveName(r.session_name(), "session_name"));
  if (r.total_bytes() <= 0) return InvalidArgument("total_bytes must be > 0, got " + std::to_string(r.total_bytes()));
  if (static_cast<std::uint64_t>(r.total_bytes()) > options_.max_upload_bytes) {
    return ResourceExhausted("total_bytes " + std::to_string(r.total_bytes()) + " exceeds the server's upload limit of " +
                             std::to_string(options_.max_upload_bytes) + " bytes");
  }
  VLMA_ASSIGN_OR_RETURN(const std::string sha, NormalisedSha256(r.sha256()));
  VLMA_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->FindAsset(r.asset()));
  VLMA_ASSIGN_OR_RETURN(const std::vector<SessionRecord> sessions, archive_->ListSessions(asset.id));
  for (const auto& s : sessions) {
    if (s.name == r.session_name()) {
      return AlreadyExists("asset '" + r.asset() + "' already has a session named '" + r.session_name() + "' (id " +
                           std::to_string(s.id) + ")");
    }
  }
  ExpireIdle();

  std::shared_ptr<Entry> entry;
  std::int64_t id = 0;
  {
    // Under mu_ so that two identical BeginUpload calls get the same upload.
    std::lock_guard lock(mu_);
    std::uint64_t staged = 0, staged_asset = 0, pending = 0;  // open uploads: total bytes; bytes still to come
    for (const auto& [existing_id, e] : entries_) {
      std::lock_guard meta_lock(e->meta_mu);
      const v1::Upload& m = e->meta;
      const bool open = m.state() == v1::UPLOAD_STATE_RECEIVING || m.state() == v1::UPLOAD_STATE_COMMITTING;
      if (!open) continue;
      if (m.asset() == r.asset() && m.session_name() == r.session_name()) {
        if (m.state() == v1::UPLOAD_STATE_RECEIVING && !e->committing && m.total_bytes() == r.total_bytes() &&
            m.sha256() == sha) {
          e->last_activity = Clock::now();
          entry = e;
          id = existing_id;
          break;
        }
        return AlreadyExists(Name(existing_id) + " is already " + StateText(m.state()) + " session '" +
                             r.session_name() + "' of asset '" + r.asset() +
                             "' with another size or SHA-256; resume it, or wait for it to expire");
      }
      const auto total = static_cast<std::uint64_t>(m.total_bytes());
      staged += total;
      if (m.asset() == r.asset()) staged_asset += total;
      Result<UploadRecord> row = archive_->GetUpload(Id(existing_id));
      pending += row.ok() ? total - std::min(total, row->received_bytes) : total;
    }
    const auto want = static_cast<std::uint64_t>(r.total_bytes());
    if (!entry && staged + want > options_.max_staging_bytes) {
      return ResourceExhausted("the server's staging quota (" + GiB(options_.max_staging_bytes) + ") cannot take " +
                               GiB(want) + " more: " + GiB(staged) + " are held by open uploads; retry later");
    }
    if (!entry && staged_asset + want > options_.max_staging_bytes_per_asset) {
      return ResourceExhausted("asset '" + r.asset() + "' has " + GiB(staged_asset) +
                               " in open uploads; its staging quota (" + GiB(options_.max_staging_bytes_per_asset) +
                               ") cannot take " + GiB(want) + " more; retry later");
    }
    if (!entry) {
      Result<std::uint64_t> free_bytes = options_.testing_free_bytes > 0 ? Result<std::uint64_t>(options_.testing_free_bytes)
                                                                          : FreeBytes(options_.data_dir);
      VLMA_RETURN_IF_ERROR(free_bytes.status());
      const std::uint64_t needed = 2 * (pending + want) + options_.min_free_bytes;
      if (*free_bytes < needed) {
        return DiskFull("the data volume has " + GiB(*free_bytes) + " free; this upload needs " + GiB(2 * want) +
                        " (the tar and its unpacked copy) beside the " + GiB(2 * pending) +
                        " reserved by open uploads and the " + GiB(options_.min_free_bytes) + " kept free; retry later");
      }
    }
    if (!entry) {
      for (;;) {
        id = next_id_++;
        UploadRecord row;
        row.id = Id(id);
        row.asset_name = r.asset();
        row.total_bytes = static_cast<std::uint64_t>(r.total_bytes());
        row.sha256_hex = sha;
        Status s = archive_->CreateUpload(row);
        if (s.ok()) break;
        if (s.code() != StatusCode::kAlreadyExists) return s;  // another server's id: take the next
      }
      entry = std::make_shared<Entry>();
      entry->last_activity = Clock::now();
      v1::Upload& m = entry->meta;
      m.set_upload_id(id);
      m.set_asset(r.asset());
      m.set_session_name(r.session_name());
      m.set_total_bytes(r.total_bytes());
      m.set_sha256(sha);
      m.set_state(v1::UPLOAD_STATE_RECEIVING);
      *m.mutable_create_time() = TimestampFromNs(NowNs());
      Status s = WriteAt(PartPath(id), 0, {});
      if (s.ok()) s = WriteMeta(MetaPath(id), m);
      if (!s.ok()) {
        (void)archive_->SetUploadState(Id(id), UploadState::kAborted);
        RemoveQuietly(PartPath(id));
        return s;
      }
      entries_[id] = entry;
    }
  }
  return Describe(id, *entry);
}

// ---------------------------------------------------------------- chunks

Result<std::int64_t> UploadManager::Chunk(std::int64_t upload_id, std::int64_t offset, std::string_view data,
                                          std::optional<std::uint32_t> crc) {
  VLMA_ASSIGN_OR_RETURN(std::shared_ptr<Entry> e, Find(upload_id));
  const std::string name = Name(upload_id);
  if (!crc) return InvalidArgument(name + ": crc32 of the chunk is required");
  if (data.empty()) return InvalidArgument(name + ": empty chunk (data must hold 1.." + std::to_string(options_.max_chunk_bytes) + " bytes)");
  if (data.size() > options_.max_chunk_bytes) {
    return ResourceExhausted(name + ": chunk of " + std::to_string(data.size()) + " bytes exceeds max_chunk_bytes " +
                             std::to_string(options_.max_chunk_bytes));
  }
  if (offset < 0) return InvalidArgument(name + ": negative offset " + std::to_string(offset));
  const std::uint32_t actual = Crc32(data);
  if (actual != *crc) {
    char buf[96];
    std::snprintf(buf, sizeof buf, ": crc32 mismatch (declared %08x, data has %08x); nothing stored", *crc, actual);
    return DataLoss(name + buf);
  }
  if (e->committing) return FailedPrecondition(name + " is committing; no more chunks are accepted");
  std::lock_guard lock(e->mu);
  VLMA_ASSIGN_OR_RETURN(const UploadRecord row, archive_->GetUpload(Id(upload_id)));
  if (row.state != UploadState::kOpen) {
    std::lock_guard meta_lock(e->meta_mu);
    return FailedPrecondition(name + " is " + StateText(e->meta.state()) + "; it accepts no more chunks");
  }
  const auto received = static_cast<std::int64_t>(row.received_bytes);
  const auto total = static_cast<std::int64_t>(row.total_bytes);
  if (offset > received) {
    return OutOfRange(name + ": chunk offset " + std::to_string(offset) + " is beyond received_bytes " +
                      std::to_string(received) + "; resend from offset " + std::to_string(received));
  }
  const auto end = offset + static_cast<std::int64_t>(data.size());
  if (end > total) {
    return OutOfRange(name + ": chunk [" + std::to_string(offset) + ", " + std::to_string(end) +
                      ") extends past total_bytes " + std::to_string(total));
  }
  {
    std::lock_guard meta_lock(e->meta_mu);
    e->last_activity = Clock::now();
  }
  if (end <= received) return received;  // every byte already stored
  const auto skip = static_cast<size_t>(received - offset);
  Status written;
  if (options_.testing_fail_writes_after_bytes > 0) {
    std::lock_guard budget(mu_);
    written = WriteAt(PartPath(upload_id), static_cast<std::uint64_t>(received), data.substr(skip), options_.durable_chunks,
                      &write_budget_);
  } else {
    written = WriteAt(PartPath(upload_id), static_cast<std::uint64_t>(received), data.substr(skip), options_.durable_chunks);
  }
  if (IsDiskFull(written)) {
    return Status(written.code(), name + ": " + written.message() + "; the upload keeps its " + std::to_string(received) +
                                      " bytes: resend from offset " + std::to_string(received) + " later");
  }
  VLMA_RETURN_IF_ERROR(written);
  VLMA_RETURN_IF_ERROR(archive_->UpdateUploadReceived(Id(upload_id), static_cast<std::uint64_t>(end)));
  return end;
}

Result<v1::Upload> UploadManager::Get(std::int64_t upload_id) {
  VLMA_ASSIGN_OR_RETURN(std::shared_ptr<Entry> e, Find(upload_id));
  return Describe(upload_id, *e);
}

// ---------------------------------------------------------------- commit

Status UploadManager::FailCommit(std::int64_t upload_id, Entry& e, const Status& error) {
  const Status out = error.WithContext(Name(upload_id));
  if (IsTransient(error)) {
    (void)UpdateMeta(e, MetaPath(upload_id), [](v1::Upload& m) { m.set_state(v1::UPLOAD_STATE_RECEIVING); });
  } else {
    (void)archive_->SetUploadState(Id(upload_id), UploadState::kAborted);
    RemoveQuietly(PartPath(upload_id));
    (void)UpdateMeta(e, MetaPath(upload_id), [&out](v1::Upload& m) {
      m.set_state(v1::UPLOAD_STATE_FAILED);
      m.set_message(out.ToString());
    });
  }
  e.committing = false;
  return out;
}

Status UploadManager::Ingest(std::int64_t upload_id, Entry& e, std::int64_t* session_id) {
  v1::Upload meta;
  {
    std::lock_guard lock(e.meta_mu);
    meta = e.meta;
  }
  const fs::path part = PartPath(upload_id);
  std::error_code ec;
  const std::uint64_t size = fs::file_size(part, ec);
  const auto total = static_cast<std::uint64_t>(meta.total_bytes());
  if (ec || size < total) {
    return DataLoss("the stored bytes are shorter (" + std::to_string(ec ? 0 : size) + ") than total_bytes " +
                    std::to_string(total) + "; begin a new upload");
  }
  if (size > total) {
    fs::resize_file(part, total, ec);  // bytes of a write interrupted by a crash
    if (ec) return Internal("cannot truncate " + part.string() + ": " + ec.message());
  }
  VLMA_RETURN_IF_ERROR(FsyncFile(part));
  VLMA_ASSIGN_OR_RETURN(const std::string sha, Sha256File(part));
  if (sha != meta.sha256()) {
    return DataLoss("SHA-256 of the received bytes is " + sha + " but the upload declared " + meta.sha256() +
                    "; the upload is discarded");
  }
  const RemoveOnExit staging{StagingPath(upload_id)};
  RemoveQuietly(staging.path);
  Result<TarExtractStats> unpacked = ExtractTar(part, staging.path, options_.tar);
  if (!unpacked.ok()) {
    const Status& s = unpacked.status();
    return s.code() == StatusCode::kInternal || IsDiskFull(s) ? s : InvalidArgument(s.message());
  }
  SessionReport report;
  Result<Session> session = LoadSession(staging.path, options_.load, &report);
  if (!session.ok()) {
    std::string problems = report.ToString();
    if (problems.empty()) problems = session.status().message();
    while (!problems.empty() && problems.back() == '\n') problems.pop_back();
    return InvalidArgument("the session in the tar is invalid (" + std::to_string(report.errors()) +
                           " error(s)):\n" + problems);
  }

  const auto asset_lock = AssetLock(meta.asset());
  std::lock_guard lock(*asset_lock);
  VLMA_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->FindAsset(meta.asset()));
  std::optional<Vocabulary> vocabulary;
  if (asset.has_vocabulary) {
    VLMA_ASSIGN_OR_RETURN(vocabulary, archive_->GetAssetVocabulary(asset.id));
  }
  Result<NewSession> prepared = PrepareSession(*session, meta.session_name(), vocabulary ? &*vocabulary : nullptr,
                                               asset.frame_session_id == 0, options_.ingest);
  if (!prepared.ok()) return prepared.status().WithContext("preparing the session");
  prepared->metadata.extra[kImageCountKey] = std::to_string(session->images.size());
  Result<std::int64_t> id = archive_->InsertSession(asset.id, *prepared);
  if (!id.ok()) {
    if (id.status().code() == StatusCode::kAlreadyExists) {
      return AlreadyExists("asset '" + meta.asset() + "' already has a session named '" + meta.session_name() + "'");
    }
    return id.status().WithContext("archiving the session");
  }
  *session_id = *id;
  return Status::Ok();
}

Result<v1::Upload> UploadManager::Commit(std::int64_t upload_id) {
  VLMA_ASSIGN_OR_RETURN(std::shared_ptr<Entry> e, Find(upload_id));
  const std::string name = Name(upload_id);
  std::lock_guard lock(e->mu);
  VLMA_ASSIGN_OR_RETURN(const UploadRecord row, archive_->GetUpload(Id(upload_id)));
  if (row.state != UploadState::kOpen) {
    std::lock_guard meta_lock(e->meta_mu);
    std::string detail = e->meta.state() == v1::UPLOAD_STATE_COMMITTED
                             ? " (session " + std::to_string(e->meta.session_id()) + ")"
                             : (e->meta.message().empty() ? "" : ": " + e->meta.message());
    return FailedPrecondition(name + " is " + StateText(e->meta.state()) + detail);
  }
  if (row.received_bytes != row.total_bytes) {
    return FailedPrecondition(name + " has received " + std::to_string(row.received_bytes) + " of " +
                              std::to_string(row.total_bytes) + " bytes; send the rest from offset " +
                              std::to_string(row.received_bytes) + " before committing");
  }
  e->committing = true;
  // A failure here (a full disk: no room for the small .pb) is transient like the rest:
  // FailCommit returns the upload to RECEIVING instead of leaving it COMMITTING.
  Status s = UpdateMeta(*e, MetaPath(upload_id), [](v1::Upload& m) { m.set_state(v1::UPLOAD_STATE_COMMITTING); });
  if (!s.ok()) return FailCommit(upload_id, *e, s);
  std::int64_t session_id = 0;
  s = Ingest(upload_id, *e, &session_id);
  if (!s.ok()) return FailCommit(upload_id, *e, s);
  s = archive_->SetUploadState(Id(upload_id), UploadState::kCommitted);
  if (!s.ok()) return FailCommit(upload_id, *e, s);
  RemoveQuietly(PartPath(upload_id));
  (void)UpdateMeta(*e, MetaPath(upload_id), [session_id](v1::Upload& m) {
    m.set_state(v1::UPLOAD_STATE_COMMITTED);
    m.set_session_id(session_id);
    m.clear_message();
  });
  e->committing = false;
  return Describe(upload_id, *e);
}

// ---------------------------------------------------------------- expiry

size_t UploadManager::ExpireIdle() {
  std::vector<std::pair<std::int64_t, std::shared_ptr<Entry>>> idle;
  const auto now = Clock::now();
  {
    std::lock_guard lock(mu_);
    for (const auto& [id, e] : entries_) {
      std::lock_guard meta_lock(e->meta_mu);
      if (e->meta.state() == v1::UPLOAD_STATE_RECEIVING && !e->committing && now - e->last_activity > options_.expiry) {
        idle.emplace_back(id, e);
      }
    }
  }
  size_t n = 0;
  for (auto& [id, e] : idle) {
    std::unique_lock lock(e->mu, std::try_to_lock);
    if (!lock.owns_lock() || e->committing) continue;
    if (!archive_->SetUploadState(Id(id), UploadState::kAborted).ok()) continue;
    RemoveQuietly(PartPath(id));
    const auto secs = options_.expiry.count();
    (void)UpdateMeta(*e, MetaPath(id), [secs](v1::Upload& m) {
      m.set_state(v1::UPLOAD_STATE_EXPIRED);
      m.set_message("expired after " + std::to_string(secs) + " s without a chunk; its bytes were removed");
    });
    ++n;
  }
  return n;
}

size_t UploadManager::OpenCount() {
  std::lock_guard lock(mu_);
  size_t n = 0;
  for (const auto& [id, e] : entries_) {
    std::lock_guard meta_lock(e->meta_mu);
    if (e->meta.state() == v1::UPLOAD_STATE_RECEIVING || e->meta.state() == v1::UPLOAD_STATE_COMMITTING) ++n;
  }
  return n;
}

}  // namespace vlma::server
