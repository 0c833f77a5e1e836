#include "server/service.h"

#include <algorithm>
#include <map>
#include <set>
#include <system_error>

#include "server/convert.h"
#include "server/files.h"
#include "server/queries.h"
#include "server/service_internal.h"
#include "server/status_map.h"

namespace vlma::server {

namespace fs = std::filesystem;

/// What the metrics callbacks read: the live service, or nothing once it is gone.
struct AlignmentServiceImpl::Gauges {
  std::mutex mu;
  AlignmentServiceImpl* service = nullptr;

  template <class F>
  double Read(F f) {
    std::lock_guard lock(mu);
    return service ? f(*service) : 0.0;
  }
};

namespace {

constexpr const char* kUploadIdMetadata = "x-vlma-upload-id";

grpc::Status Invalid(const std::string& m) { return {grpc::StatusCode::INVALID_ARGUMENT, m}; }

/// An export frame "session:<id>" must name a session the caller may see (its own asset's,
/// else the id is answered as unknown).
Status CheckFrameVisible(Authorizer& auth, grpc::ServerContext* ctx, const Principal& p, const std::string& frame) {
  const Result<std::int64_t> other = FrameSessionId(frame);
  if (!other.ok() || *other == 0) return Status::Ok();  // the query answers bad frames
  return auth.CheckSession(ctx, p, *other);
}

/// The request UploadSession authorizes with (its real one is the stream's first message).
const v1::UploadSessionRequest kNoRequest;

}  // namespace

Status RequireId(std::int64_t id, const std::string& field) {
  if (id <= 0) return InvalidArgument(field + " is required (> 0), got " + std::to_string(id));
  return Status::Ok();
}

size_t PageSize(int requested, const ServerOptions& o) {
  if (requested <= 0) return static_cast<size_t>(o.default_page_size);
  return static_cast<size_t>(std::min(requested, o.max_page_size));
}

Result<std::string> TokenBody(const std::string& token, char tag) {
  if (token.empty()) return std::string();
  if (token.size() < 2 || token[0] != tag) return InvalidArgument("page_token '" + token + "' is invalid");
  return token.substr(1);
}

Result<std::int64_t> TokenNumber(const std::string& token, char tag) {
  VLMA_ASSIGN_OR_RETURN(const std::string body, TokenBody(token, tag));
  if (body.empty()) return std::int64_t{0};
  char* end = nullptr;
  const long long v = std::strtoll(body.c_str(), &end, 10);
  if (!end || *end != '\0' || v < 0) return InvalidArgument("page_token '" + token + "' is invalid");
  return static_cast<std::int64_t>(v);
}


// ---------------------------------------------------------------- set-up

Status ServerOptions::Validate() const {
  if (data_dir.empty()) return InvalidArgument("ServerOptions.data_dir is required");
  if (workers < 1 || workers > 64) return InvalidArgument("ServerOptions.workers must be in [1, 64]");
  if (job_queue_capacity < 1) return InvalidArgument("ServerOptions.job_queue_capacity must be >= 1");
  if (max_upload_bytes == 0) return InvalidArgument("ServerOptions.max_upload_bytes must be > 0");
  if (max_chunk_bytes == 0 || max_chunk_bytes > (256ull << 20)) {
    return InvalidArgument("ServerOptions.max_chunk_bytes must be in [1, 256 MiB]");
  }
  if (upload_expiry.count() <= 0) return InvalidArgument("ServerOptions.upload_expiry must be > 0");
  if (default_page_size < 1 || max_page_size < default_page_size) {
    return InvalidArgument("ServerOptions page sizes: need 1 <= default_page_size <= max_page_size");
  }
  if (!(default_map_voxel_m >= 0.01 && default_map_voxel_m <= 100)) {
    return InvalidArgument("ServerOptions.default_map_voxel_m must be in [0.01, 100] m");
  }
  if (max_map_chunk_bytes < 1024 || max_map_chunk_bytes > (4u << 20)) {
    return InvalidArgument("ServerOptions.max_map_chunk_bytes must be in [1 KiB, 4 MiB]");
  }
  if (progress_interval.count() < 0) return InvalidArgument("ServerOptions.progress_interval must be >= 0");
  if (watch_poll.count() <= 0) return InvalidArgument("ServerOptions.watch_poll must be > 0");
  if (max_streams < 1) return InvalidArgument("ServerOptions.max_streams must be >= 1");
  if (detect_changes) VLMA_RETURN_IF_ERROR(changes.Validate().WithContext("ServerOptions.changes"));
  VLMA_RETURN_IF_ERROR(pipeline.Validate().WithContext("ServerOptions.pipeline"));
  IngestOptions ingest_with_pipeline = ingest;
  ingest_with_pipeline.pipeline = pipeline;
  VLMA_RETURN_IF_ERROR(ingest_with_pipeline.Validate().WithContext("ServerOptions.ingest"));
  VLMA_RETURN_IF_ERROR(tar.Validate().WithContext("ServerOptions.tar"));
  VLMA_RETURN_IF_ERROR(map.Validate().WithContext("ServerOptions.map"));
  return archive.Validate().WithContext("ServerOptions.archive");
}

AlignmentServiceImpl::AlignmentServiceImpl(ServerOptions options)
    : options_(std::move(options)), gauges_(std::make_shared<Gauges>()) {}

Result<std::unique_ptr<AlignmentServiceImpl>> AlignmentServiceImpl::Create(const ServerOptions& options) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<AlignmentServiceImpl> s(new AlignmentServiceImpl(options));
  std::error_code ec;
  fs::create_directories(options.data_dir, ec);
  if (ec) return Internal("cannot create the data directory " + options.data_dir.string() + ": " + ec.message());
  VLMA_ASSIGN_OR_RETURN(s->archive_, Archive::Open(options.data_dir / "archive.db", options.archive));
  s->map_ = std::make_unique<MapTiles>(*s->archive_, options.map);
  ArchiveOptions access = options.archive;
  access.busy_timeout_ms = std::max(access.busy_timeout_ms, 60000);  // an audit row waits out a long ingest
  VLMA_ASSIGN_OR_RETURN(s->access_archive_, Archive::Open(options.data_dir / "archive.db", access));
  s->authorizer_ = std::make_unique<Authorizer>(s->access_archive_.get(), s->archive_.get(), options.auth);
  std::vector<std::string> paths;  // longest first: the canonical and the given spelling
  for (const fs::path& p : {fs::weakly_canonical(options.data_dir, ec), fs::absolute(options.data_dir, ec), options.data_dir}) {
    if (p.is_absolute() && p.string().size() > 1) paths.push_back(p.string());  // (never a bare word)
  }
  std::sort(paths.begin(), paths.end(), [](const std::string& a, const std::string& b) { return a.size() > b.size(); });
  s->authorizer_->SetRedactedPaths(paths);

  UploadOptions u;
  u.data_dir = options.data_dir;
  u.max_upload_bytes = options.max_upload_bytes;
  u.max_chunk_bytes = options.max_chunk_bytes;
  u.expiry = options.upload_expiry;
  u.max_staging_bytes = options.max_staging_bytes;
  u.max_staging_bytes_per_asset = options.max_staging_bytes_per_asset;
  u.min_free_bytes = options.min_free_bytes;
  u.tar = options.tar;
  u.load = options.load;
  u.ingest = options.ingest;
  u.ingest.pipeline = options.pipeline;
  VLMA_ASSIGN_OR_RETURN(s->uploads_, UploadManager::Open(s->archive_.get(), std::move(u)));

  JobOptions j;
  j.workers = options.workers;
  j.queue_capacity = options.job_queue_capacity;
  j.progress_interval = options.progress_interval;
  j.pipeline = options.pipeline;
  j.detect_changes = options.detect_changes;
  j.changes = options.changes;
  VLMA_ASSIGN_OR_RETURN(s->jobs_, JobRunner::Start(s->archive_.get(), std::move(j)));
  s->gauges_->service = s.get();
  return s;
}

AlignmentServiceImpl::~AlignmentServiceImpl() {
  {
    std::lock_guard lock(gauges_->mu);
    gauges_->service = nullptr;
  }
  if (jobs_) jobs_->Stop();
}

Status AlignmentServiceImpl::RegisterMetrics(MetricsRegistry* registry) {
  if (!registry) return InvalidArgument("RegisterMetrics: null registry");
  const auto g = gauges_;
  VLMA_RETURN_IF_ERROR(registry->AddCallbackGauge("vlma_jobs_queued", "Alignment jobs waiting for a worker.", [g] {
    return g->Read([](AlignmentServiceImpl& s) { return static_cast<double>(s.jobs_->queued()); });
  }));
  VLMA_RETURN_IF_ERROR(registry->AddCallbackGauge("vlma_jobs_running", "Alignment jobs running now.", [g] {
    return g->Read([](AlignmentServiceImpl& s) { return static_cast<double>(s.jobs_->running()); });
  }));
  VLMA_RETURN_IF_ERROR(registry->AddCallbackGauge("vlma_uploads_open", "Uploads receiving or committing.", [g] {
    return g->Read([](AlignmentServiceImpl& s) { return static_cast<double>(s.uploads_->OpenCount()); });
  }));
  return registry->AddCallbackGauge("vlma_archive_bytes", "Size of the archive database and its WAL, bytes.", [g] {
    return g->Read([](AlignmentServiceImpl& s) {
      auto b = s.archive_->SizeBytes();
      return b.ok() ? static_cast<double>(*b) : 0.0;
    });
  });
}

Result<std::shared_ptr<void>> AlignmentServiceImpl::TakeStreamSlot(const char* what) {
  std::lock_guard lock(streams_mu_);
  if (streams_ >= options_.max_streams) {
    return ResourceExhausted(std::string(what) + ": the server already serves " + std::to_string(streams_) +
                             " long-lived streams (its limit); retry later or poll GetJob");
  }
  ++streams_;
  return std::shared_ptr<void>(nullptr, [this](void*) {
    std::lock_guard release(streams_mu_);
    --streams_;
  });
}

Result<v1::Asset> AlignmentServiceImpl::DescribeAsset(const AssetRecord& asset) {
  return ToProto(asset);
}

Result<v1::Session> AlignmentServiceImpl::DescribeSession(const SessionRecord& s) {
  VLMA_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->GetAsset(s.asset_id));
  JobFilter f;
  f.session_id = s.id;
  VLMA_ASSIGN_OR_RETURN(const std::vector<JobRecord> jobs, archive_->ListJobs(f));
  return ToProto(s, asset.name, jobs.empty() ? 0 : jobs.back().id);
}

Result<v1::Session> AlignmentServiceImpl::DescribeSession(std::int64_t session_id) {
  VLMA_ASSIGN_OR_RETURN(const SessionRecord s, archive_->GetSession(session_id));
  return DescribeSession(s);
}

// ---------------------------------------------------------------- assets

grpc::Status AlignmentServiceImpl::CreateAsset(grpc::ServerContext* ctx, const v1::CreateAssetRequest* r, v1::Asset* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(ValidateAssetName(r->name(), "name"));
  if (r->display_name().size() > 256) return Invalid("display_name is longer than 256 bytes");
  if (r->description().size() > 16384) return Invalid("description is longer than 16 KiB");
  Result<std::int64_t> id = archive_->CreateAsset(r->name(), r->display_name(), r->description());
  if (!id.ok() && id.status().code() == StatusCode::kAlreadyExists) {
    return {grpc::StatusCode::ALREADY_EXISTS, "asset '" + r->name() + "' already exists"};
  }
  VLMA_GRPC_RETURN_IF_ERROR(id.status());
  VLMA_GRPC_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->GetAsset(*id));
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, DescribeAsset(asset));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::ListAssets(grpc::ServerContext* ctx, const v1::ListAssetsRequest* r,
                                              v1::ListAssetsResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::string after, TokenBody(r->page_token(), 'a'));
  const size_t limit = PageSize(r->page_size(), options_);
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::vector<AssetRecord> assets, archive_->ListAssets());
  for (const AssetRecord& a : assets) {
    if (!after.empty() && a.name <= after) continue;
    if (!principal.CanSee(a.name)) continue;
    if (static_cast<size_t>(out->assets_size()) == limit) {
      out->set_next_page_token("a" + out->assets(out->assets_size() - 1).name());
      break;
    }
    VLMA_GRPC_ASSIGN_OR_RETURN(*out->add_assets(), DescribeAsset(a));
  }
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetAsset(grpc::ServerContext* ctx, const v1::GetAssetRequest* r, v1::Asset* out) {
  VLMA_AUTHORIZE(ctx, r);
  if (r->name().empty()) return Invalid("name is required");
  VLMA_GRPC_RETURN_IF_ERROR(ValidateArchiveName(r->name(), "name"));
  Result<AssetRecord> asset = archive_->FindAsset(r->name());
  if (!asset.ok() && asset.status().code() == StatusCode::kNotFound) {
    return {grpc::StatusCode::NOT_FOUND, "asset '" + r->name() + "' not found"};
  }
  VLMA_GRPC_RETURN_IF_ERROR(asset.status());
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, DescribeAsset(*asset));
  return grpc::Status::OK;
}

// ---------------------------------------------------------------- uploads

grpc::Status AlignmentServiceImpl::BeginUpload(grpc::ServerContext* ctx, const v1::BeginUploadRequest* r, v1::Upload* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, uploads_->Begin(*r));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::UploadChunk(grpc::ServerContext* ctx, const v1::UploadChunkRequest* r,
                                               v1::UploadChunkResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->upload_id(), "upload_id"));
  const std::optional<std::uint32_t> crc = r->has_crc32() ? std::optional<std::uint32_t>(r->crc32()) : std::nullopt;
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::int64_t received, uploads_->Chunk(r->upload_id(), r->offset(), r->data(), crc));
  out->set_upload_id(r->upload_id());
  out->set_received_bytes(received);
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetUpload(grpc::ServerContext* ctx, const v1::GetUploadRequest* r, v1::Upload* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->upload_id(), "upload_id"));
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, uploads_->Get(r->upload_id()));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::CommitUpload(grpc::ServerContext* ctx, const v1::CommitUploadRequest* r,
                                                v1::Session* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->upload_id(), "upload_id"));
  VLMA_GRPC_ASSIGN_OR_RETURN(const v1::Upload upload, uploads_->Commit(r->upload_id()));
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, DescribeSession(upload.session_id()));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::UploadSession(grpc::ServerContext* ctx,
                                                 grpc::ServerReader<v1::UploadSessionRequest>* reader,
                                                 v1::UploadSessionResponse* out) {
  VLMA_AUTHORIZE(ctx, &kNoRequest);
  v1::UploadSessionRequest msg;
  if (!reader->Read(&msg)) {
    return Invalid("empty UploadSession stream: the first message must be `begin` or `resume_upload_id`");
  }
  v1::Upload upload;
  if (msg.has_begin()) {
    VLMA_GRPC_RETURN_IF_ERROR(authorizer_->CheckAsset(ctx, principal, msg.begin().asset()));
    VLMA_GRPC_ASSIGN_OR_RETURN(upload, uploads_->Begin(msg.begin()));
  } else if (msg.kind_case() == v1::UploadSessionRequest::kResumeUploadId) {
    VLMA_GRPC_RETURN_IF_ERROR(RequireId(msg.resume_upload_id(), "resume_upload_id"));
    VLMA_GRPC_RETURN_IF_ERROR(authorizer_->CheckUpload(ctx, principal, msg.resume_upload_id()));
    VLMA_GRPC_ASSIGN_OR_RETURN(upload, uploads_->Get(msg.resume_upload_id()));
    if (upload.state() != v1::UPLOAD_STATE_RECEIVING) {
      return {grpc::StatusCode::FAILED_PRECONDITION,
              "upload " + std::to_string(upload.upload_id()) + " is not receiving; begin a new upload"};
    }
  } else {
    return Invalid("the first UploadSession message must be `begin` or `resume_upload_id`, not a chunk");
  }
  const std::int64_t id = upload.upload_id();
  const std::string name = "upload " + std::to_string(id);
  // The id reaches the client before any chunk, so it can resume a broken stream.
  ctx->AddInitialMetadata(kUploadIdMetadata, std::to_string(id));
  reader->SendInitialMetadata();
  size_t index = 1;
  while (reader->Read(&msg)) {
    ++index;
    if (ctx->IsCancelled()) return {grpc::StatusCode::CANCELLED, name + ": stream cancelled"};
    if (!msg.has_chunk()) {
      return Invalid(name + ": stream message " + std::to_string(index) + " is not a chunk (only the first may be begin/resume)");
    }
    const v1::UploadChunkData& c = msg.chunk();
    const std::optional<std::uint32_t> crc = c.has_crc32() ? std::optional<std::uint32_t>(c.crc32()) : std::nullopt;
    VLMA_GRPC_RETURN_IF_ERROR(uploads_->Chunk(id, c.offset(), c.data(), crc).status());
  }
  if (ctx->IsCancelled()) return {grpc::StatusCode::CANCELLED, name + ": stream cancelled; the upload stays receiving"};
  VLMA_GRPC_ASSIGN_OR_RETURN(upload, uploads_->Get(id));
  if (upload.received_bytes() != upload.total_bytes()) {
    return {grpc::StatusCode::FAILED_PRECONDITION,
            name + ": the stream ended after " + std::to_string(upload.received_bytes()) + " of " +
                std::to_string(upload.total_bytes()) + " bytes; the upload stays receiving (resume_upload_id " +
                std::to_string(id) + ")"};
  }
  VLMA_GRPC_ASSIGN_OR_RETURN(*out->mutable_upload(), uploads_->Commit(id));
  VLMA_GRPC_ASSIGN_OR_RETURN(*out->mutable_session(), DescribeSession(out->upload().session_id()));
  return grpc::Status::OK;
}

// ---------------------------------------------------------------- sessions

grpc::Status AlignmentServiceImpl::GetSession(grpc::ServerContext* ctx, const v1::GetSessionRequest* r, v1::Session* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->session_id(), "session_id"));
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, DescribeSession(r->session_id()));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::ListSessions(grpc::ServerContext* ctx, const v1::ListSessionsRequest* r,
                                                v1::ListSessionsResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  if (r->asset().empty()) return Invalid("asset is required");
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::int64_t offset, TokenNumber(r->page_token(), 'o'));
  const size_t limit = PageSize(r->page_size(), options_);
  VLMA_GRPC_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->FindAsset(r->asset()));
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::vector<SessionRecord> sessions, SessionsByCaptureTime(*archive_, asset.id));
  JobFilter all;
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::vector<JobRecord> jobs, archive_->ListJobs(all));
  std::map<std::int64_t, std::int64_t> latest_job;
  for (const JobRecord& j : jobs) latest_job[j.session_id] = j.id;  // by id: the last wins
  for (size_t i = static_cast<size_t>(offset); i < sessions.size(); ++i) {
    if (static_cast<size_t>(out->sessions_size()) == limit) {
      out->set_next_page_token("o" + std::to_string(i));
      break;
    }
    *out->add_sessions() = ToProto(sessions[i], asset.name, latest_job.count(sessions[i].id) ? latest_job[sessions[i].id] : 0);
  }
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::DeleteSession(grpc::ServerContext* ctx, const v1::DeleteSessionRequest* r,
                                                 v1::DeleteSessionResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->session_id(), "session_id"));
  const std::int64_t id = r->session_id();
  std::lock_guard lock(delete_mu_);
  VLMA_GRPC_ASSIGN_OR_RETURN(const SessionRecord session, archive_->GetSession(id));
  VLMA_GRPC_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->GetAsset(session.asset_id));
  if (!r->force() && asset.frame_session_id == id) {
    return {grpc::StatusCode::FAILED_PRECONDITION, "session " + std::to_string(id) + " ('" + session.name +
                                                       "') is the root of asset '" + asset.name +
                                                       "' (it defines the asset frame); pass force to delete it"};
  }
  VLMA_GRPC_RETURN_IF_ERROR(archive_->DeleteSession(id, r->force()));
  out->set_session_id(id);
  return grpc::Status::OK;
}

// ---------------------------------------------------------------- jobs

grpc::Status AlignmentServiceImpl::AlignSession(grpc::ServerContext* ctx, const v1::AlignSessionRequest* r, v1::Job* out) {
  VLMA_AUTHORIZE(ctx, r);
  for (const std::int64_t ref : r->options().reference_session_ids()) {
    VLMA_GRPC_RETURN_IF_ERROR(authorizer_->CheckSession(ctx, principal, ref));
  }
  VLMA_GRPC_RETURN_IF_ERROR(authorizer_->CheckSession(ctx, principal, r->options().changes_reference_session_id()));
  VLMA_GRPC_ASSIGN_OR_RETURN(const JobRecord job, jobs_->Submit(*r));
  *out = ToProto(job);
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetJob(grpc::ServerContext* ctx, const v1::GetJobRequest* r, v1::Job* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->job_id(), "job_id"));
  VLMA_GRPC_ASSIGN_OR_RETURN(const JobRecord job, archive_->GetJob(r->job_id()));
  *out = ToProto(job);
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::ListJobs(grpc::ServerContext* ctx, const v1::ListJobsRequest* r,
                                            v1::ListJobsResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  if (r->session_id() < 0) return Invalid("session_id must be >= 0 (0: all sessions)");
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::int64_t before, TokenNumber(r->page_token(), 'j'));
  std::set<JobState> states;
  for (int s : r->states()) {
    VLMA_GRPC_ASSIGN_OR_RETURN(const std::optional<JobState> st, FromProto(static_cast<v1::JobState>(s)));
    if (st) states.insert(*st);
  }
  const size_t limit = PageSize(r->page_size(), options_);
  JobFilter f;
  if (r->session_id() > 0) {
    VLMA_GRPC_RETURN_IF_ERROR(archive_->GetSession(r->session_id()).status());
    f.session_id = r->session_id();
  }
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::vector<JobRecord> jobs, archive_->ListJobs(f));
  std::map<std::int64_t, bool> visible;  // session id -> in the caller's scope
  const auto can_see = [&](std::int64_t session_id) {
    if (principal.all_assets) return true;
    auto [it, fresh] = visible.emplace(session_id, false);
    if (fresh) it->second = authorizer_->CheckSession(ctx, principal, session_id).ok();
    return it->second;
  };
  for (auto it = jobs.rbegin(); it != jobs.rend(); ++it) {  // newest first
    if (before > 0 && it->id >= before) continue;
    if (!states.empty() && !states.count(it->state)) continue;
    if (!can_see(it->session_id)) continue;
    if (static_cast<size_t>(out->jobs_size()) == limit) {
      out->set_next_page_token("j" + std::to_string(out->jobs(out->jobs_size() - 1).job_id()));
      break;
    }
    *out->add_jobs() = ToProto(*it);
  }
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::CancelJob(grpc::ServerContext* ctx, const v1::CancelJobRequest* r, v1::Job* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->job_id(), "job_id"));
  VLMA_GRPC_ASSIGN_OR_RETURN(const JobRecord job, jobs_->Cancel(r->job_id()));
  *out = ToProto(job);
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::WatchJob(grpc::ServerContext* ctx, const v1::WatchJobRequest* r,
                                            grpc::ServerWriter<v1::JobEvent>* writer) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(RequireId(r->job_id(), "job_id"));
  const std::int64_t id = r->job_id();
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::shared_ptr<void> slot, TakeStreamSlot("WatchJob"));
  std::uint64_t seen = jobs_->hub().Sequence();  // before the archive read: no event is missed
  VLMA_GRPC_ASSIGN_OR_RETURN(JobRecord job, archive_->GetJob(id));
  const auto event_of = [](const JobRecord& j) {
    v1::JobEvent e;
    *e.mutable_job() = ToProto(j);
    e.set_stage(j.stage);
    e.set_percent(j.percent);
    e.set_message(j.message);
    *e.mutable_time() = TimestampFromNs(std::chrono::duration_cast<std::chrono::nanoseconds>(
                                            std::chrono::system_clock::now().time_since_epoch())
                                            .count());
    return e;
  };
  if (!writer->Write(event_of(job))) return grpc::Status::OK;
  v1::JobState last_state = ToProto(job.state);
  std::string last_stage = job.stage;
  double last_percent = job.percent;
  auto last_poll = std::chrono::steady_clock::now();
  while (!IsTerminal(last_state)) {
    if (ctx->IsCancelled()) return {grpc::StatusCode::CANCELLED, "WatchJob cancelled by the client"};
    const std::vector<JobHub::Event> events = jobs_->hub().Wait(id, seen, options_.watch_poll);
    for (const JobHub::Event& e : events) {
      seen = e.seq;
      if (!writer->Write(e.event)) return grpc::Status::OK;
      last_state = e.event.job().state();
      last_stage = e.event.job().stage();
      last_percent = e.event.job().percent();
      if (IsTerminal(last_state)) return grpc::Status::OK;
    }
    // Fallback for changes made outside this process's workers (or events pruned): poll.
    const auto now = std::chrono::steady_clock::now();
    if (events.empty() && now - last_poll > std::chrono::seconds(1)) {
      last_poll = now;
      VLMA_GRPC_ASSIGN_OR_RETURN(job, archive_->GetJob(id));
      if (ToProto(job.state) != last_state || job.stage != last_stage || job.percent != last_percent) {
        if (!writer->Write(event_of(job))) return grpc::Status::OK;
        last_state = ToProto(job.state);
        last_stage = job.stage;
        last_percent = job.percent;
      }
    }
  }
  return grpc::Status::OK;
}

// ---------------------------------------------------------------- results

grpc::Status AlignmentServiceImpl::GetAlignment(grpc::ServerContext* ctx, const v1::GetAlignmentRequest* r,
                                                v1::Alignment* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, BuildAlignment(*archive_, r->session_id()));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::ExportTrajectory(grpc::ServerContext* ctx, const v1::ExportTrajectoryRequest* r,
                                                    v1::ExportTrajectoryResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(CheckFrameVisible(*authorizer_, ctx, principal, r->frame()));
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, server::ExportTrajectory(*archive_, *r));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::ExportMap(grpc::ServerContext* ctx, const v1::ExportMapRequest* r,
                                             grpc::ServerWriter<v1::MapChunk>* writer) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_RETURN_IF_ERROR(CheckFrameVisible(*authorizer_, ctx, principal, r->frame()));
  VLMA_GRPC_ASSIGN_OR_RETURN(const std::shared_ptr<void> slot, TakeStreamSlot("ExportMap"));
  VLMA_GRPC_ASSIGN_OR_RETURN(const PlyMap map, BuildMapPly(*archive_, *r, options_.default_map_voxel_m,
                                                           [ctx] { return ctx->IsCancelled(); }));
  const size_t step = options_.max_map_chunk_bytes;
  for (size_t offset = 0; offset < map.bytes.size(); offset += step) {
    if (ctx->IsCancelled()) return {grpc::StatusCode::CANCELLED, "ExportMap cancelled by the client"};
    v1::MapChunk c;
    c.set_offset(static_cast<std::int64_t>(offset));
    c.set_data(map.bytes.substr(offset, step));
    c.set_total_bytes(static_cast<std::int64_t>(map.bytes.size()));
    if (offset == 0) c.set_point_count(map.points);
    if (!writer->Write(c)) return grpc::Status::OK;
  }
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::GetAssetHistory(grpc::ServerContext* ctx, const v1::GetAssetHistoryRequest* r,
                                                   v1::AssetHistory* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, BuildHistory(*archive_, r->asset()));
  return grpc::Status::OK;
}

grpc::Status AlignmentServiceImpl::FindObservations(grpc::ServerContext* ctx, const v1::FindObservationsRequest* r,
                                                    v1::FindObservationsResponse* out) {
  VLMA_AUTHORIZE(ctx, r);
  VLMA_GRPC_ASSIGN_OR_RETURN(*out, server::FindObservations(*archive_, *r));
  return grpc::Status::OK;
}

}  // namespace vlma::server
