#pragma once
/// vlma.v1.AlignmentService over the session archive: assets, resumable uploads
/// (server/uploads.h), sessions, alignment jobs (server/jobs.h), results, exports,
/// history and observation queries (server/queries.h).
///
/// Data directory (ServerOptions::data_dir, created if missing):
///   archive.db (+ -wal, -shm)   the SQLite archive (storage/archive.h)
///   uploads/, staging/          see server/uploads.h
///
/// Errors: every RPC answers bad input with INVALID_ARGUMENT naming the field, unknown ids
/// and names with NOT_FOUND, state conflicts with FAILED_PRECONDITION; archive errors keep
/// their code (server/status_map.h). List page tokens are opaque to clients.
/// Access: every handler starts with VLMA_AUTHORIZE (server/auth.h: tokens, roles, asset
/// scopes, audit); lists are filtered to the caller's scope.
/// Streams (WatchJob, ExportMap, UploadSession) return once ServerContext::IsCancelled().
///
/// Lifetime: Create() opens the archive, marks jobs left running by an earlier process
/// INTERRUPTED, re-queues queued ones and starts the workers. Shut the Transport down
/// before destroying the service; the destructor stops the workers (a running job ends
/// INTERRUPTED and can be re-run with AlignSession).
/// Thread safety: every RPC may run concurrently with any other.

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <string>

#include "align/pipeline.h"
#include "core/status.h"
#include "server/auth.h"
#include "server/change_flow.h"
#include "server/jobs.h"
#include "server/map_tiles.h"
#include "server/metrics.h"
#include "server/uploads.h"
#include "storage/archive.h"
#include "vlma/v1/vlma.grpc.pb.h"

namespace vlma::server {

struct ServerOptions {
  std::filesystem::path data_dir;                   ///< required
  int workers = 1;                                  ///< alignment worker threads
  size_t job_queue_capacity = 64;                   ///< queued jobs before RESOURCE_EXHAUSTED
  std::uint64_t max_upload_bytes = 8ull << 30;      ///< per upload (tar size), bytes
  std::uint64_t max_chunk_bytes = 4ull << 20;       ///< per UploadChunk / stream chunk, bytes
  std::chrono::seconds upload_expiry{24 * 3600};    ///< idle RECEIVING uploads expire after this
  std::uint64_t max_staging_bytes = 64ull << 30;           ///< open uploads together, bytes
  std::uint64_t max_staging_bytes_per_asset = 32ull << 30;  ///< open uploads of one asset, bytes
  std::uint64_t min_free_bytes = 1ull << 30;               ///< kept free on the data volume, bytes
  int default_page_size = 100;                      ///< list RPCs, page_size <= 0
  int max_page_size = 1000;                         ///< list RPCs, larger page sizes are clamped
  double default_map_voxel_m = 0.10;                ///< ExportMap voxel_m <= 0, metres
  size_t max_map_chunk_bytes = 1u << 20;            ///< ExportMap chunk size, bytes
  /// Engine defaults, for ingest (index, vocabulary) and alignment alike (AlignOptions
  /// override a few fields per job).
  PipelineOptions pipeline;
  IngestOptions ingest;            ///< ingest.pipeline is replaced by `pipeline`
  /// Checks of uploaded sessions: every image decoded (truncated files refused), at most
  /// 50 MP per image.
  SessionLoadOptions load = [] {
    SessionLoadOptions l;
    l.verify_images = true;
    return l;
  }();
  TarReadOptions tar;              ///< upload tar limits (policy: the session layout)
  ArchiveOptions archive;
  MapTileOptions map;             ///< GetAssetMap / GetMapTile (server/map_tiles.h)
  std::chrono::milliseconds progress_interval{250};  ///< job progress writes / events
  std::chrono::milliseconds watch_poll{250};          ///< WatchJob/stream cancellation checks
  /// Long-lived server streams (WatchJob, ExportMap) at once, over gRPC and REST together;
  /// one more is RESOURCE_EXHAUSTED (HTTP 429), so watchers cannot take every thread.
  int max_streams = 64;
  AuthOptions auth;  ///< tokens required (default) or --insecure-no-auth
  /// Change detection after each successful alignment (vlma-server --changes; off by default:
  /// it costs about as much as the alignment, BENCHMARKS.md "Changes") and its options.
  bool detect_changes = false;
  ArchiveChangeOptions changes;
  changes::TimelineOptions timeline;  ///< GetTimeline (radius_m comes from each request)

  Status Validate() const;  ///< INVALID_ARGUMENT naming the field
};

class AlignmentServiceImpl final : public v1::AlignmentService::Service {
 public:
  static Result<std::unique_ptr<AlignmentServiceImpl>> Create(const ServerOptions& options);
  ~AlignmentServiceImpl() override;

  /// Registers gauges on `registry` (vlma_jobs_queued, vlma_jobs_running,
  /// vlma_uploads_open, vlma_archive_bytes). Their callbacks hold shared state, so the
  /// registry may outlive the service (they read 0 afterwards).
  Status RegisterMetrics(MetricsRegistry* registry);

  Archive& archive() { return *archive_; }
  /// The authorizer the AuditInterceptor must report to (Transport interceptors).
  Authorizer* authorizer() { return authorizer_.get(); }
  const ServerOptions& options() const { return options_; }

  grpc::Status CreateAsset(grpc::ServerContext*, const v1::CreateAssetRequest*, v1::Asset*) override;
  grpc::Status ListAssets(grpc::ServerContext*, const v1::ListAssetsRequest*, v1::ListAssetsResponse*) override;
  grpc::Status GetAsset(grpc::ServerContext*, const v1::GetAssetRequest*, v1::Asset*) override;
  grpc::Status BeginUpload(grpc::ServerContext*, const v1::BeginUploadRequest*, v1::Upload*) override;
  grpc::Status UploadChunk(grpc::ServerContext*, const v1::UploadChunkRequest*, v1::UploadChunkResponse*) override;
  grpc::Status GetUpload(grpc::ServerContext*, const v1::GetUploadRequest*, v1::Upload*) override;
  grpc::Status CommitUpload(grpc::ServerContext*, const v1::CommitUploadRequest*, v1::Session*) override;
  grpc::Status UploadSession(grpc::ServerContext*, grpc::ServerReader<v1::UploadSessionRequest>*,
                             v1::UploadSessionResponse*) override;
  grpc::Status GetSession(grpc::ServerContext*, const v1::GetSessionRequest*, v1::Session*) override;
  grpc::Status ListSessions(grpc::ServerContext*, const v1::ListSessionsRequest*, v1::ListSessionsResponse*) override;
  grpc::Status DeleteSession(grpc::ServerContext*, const v1::DeleteSessionRequest*,
                             v1::DeleteSessionResponse*) override;
  grpc::Status AlignSession(grpc::ServerContext*, const v1::AlignSessionRequest*, v1::Job*) override;
  grpc::Status GetJob(grpc::ServerContext*, const v1::GetJobRequest*, v1::Job*) override;
  grpc::Status ListJobs(grpc::ServerContext*, const v1::ListJobsRequest*, v1::ListJobsResponse*) override;
  grpc::Status CancelJob(grpc::ServerContext*, const v1::CancelJobRequest*, v1::Job*) override;
  grpc::Status WatchJob(grpc::ServerContext*, const v1::WatchJobRequest*, grpc::ServerWriter<v1::JobEvent>*) override;
  grpc::Status GetAlignment(grpc::ServerContext*, const v1::GetAlignmentRequest*, v1::Alignment*) override;
  grpc::Status ExportTrajectory(grpc::ServerContext*, const v1::ExportTrajectoryRequest*,
                                v1::ExportTrajectoryResponse*) override;
  grpc::Status ExportMap(grpc::ServerContext*, const v1::ExportMapRequest*, grpc::ServerWriter<v1::MapChunk>*) override;
  grpc::Status GetAssetHistory(grpc::ServerContext*, const v1::GetAssetHistoryRequest*, v1::AssetHistory*) override;
  grpc::Status FindObservations(grpc::ServerContext*, const v1::FindObservationsRequest*,
                                v1::FindObservationsResponse*) override;
  // The asset map, thumbnails, server info (service_web.cpp).
  grpc::Status GetAssetMap(grpc::ServerContext*, const v1::GetAssetMapRequest*, v1::AssetMap*) override;
  grpc::Status GetMapTile(grpc::ServerContext*, const v1::GetMapTileRequest*, v1::MapTile*) override;
  grpc::Status GetThumbnail(grpc::ServerContext*, const v1::GetThumbnailRequest*, v1::Thumbnail*) override;
  grpc::Status GetServerInfo(grpc::ServerContext*, const v1::GetServerInfoRequest*, v1::ServerInfo*) override;
  // Access (service_access.cpp).
  grpc::Status CreateToken(grpc::ServerContext*, const v1::CreateTokenRequest*, v1::CreateTokenResponse*) override;
  grpc::Status ListTokens(grpc::ServerContext*, const v1::ListTokensRequest*, v1::ListTokensResponse*) override;
  grpc::Status RevokeToken(grpc::ServerContext*, const v1::RevokeTokenRequest*, v1::Token*) override;
  grpc::Status ListAuditEvents(grpc::ServerContext*, const v1::ListAuditEventsRequest*,
                               v1::ListAuditEventsResponse*) override;
  // Changes and timelines (service_changes.cpp).
  grpc::Status ListChanges(grpc::ServerContext*, const v1::ListChangesRequest*, v1::ListChangesResponse*) override;
  grpc::Status GetChange(grpc::ServerContext*, const v1::GetChangeRequest*, v1::Change*) override;
  grpc::Status ExportChangeMap(grpc::ServerContext*, const v1::ExportChangeMapRequest*,
                               grpc::ServerWriter<v1::ChangeMapChunk>*) override;
  grpc::Status GetTimeline(grpc::ServerContext*, const v1::GetTimelineRequest*, v1::Timeline*) override;

  struct Gauges;  ///< shared with the metrics callbacks (service.cpp)

 private:
  explicit AlignmentServiceImpl(ServerOptions options);
  Result<v1::Asset> DescribeAsset(const AssetRecord& asset);
  Result<v1::Session> DescribeSession(const SessionRecord& session);
  Result<v1::Session> DescribeSession(std::int64_t session_id);
  /// A slot of the max_streams budget, released when the returned handle is destroyed;
  /// RESOURCE_EXHAUSTED when none is free.
  Result<std::shared_ptr<void>> TakeStreamSlot(const char* what);

  ServerOptions options_;
  std::unique_ptr<Archive> archive_;
  std::unique_ptr<Archive> access_archive_;  ///< tokens and audit: a connection of their own
  std::unique_ptr<Authorizer> authorizer_;
  std::unique_ptr<UploadManager> uploads_;
  std::unique_ptr<JobRunner> jobs_;
  std::shared_ptr<Gauges> gauges_;
  std::unique_ptr<MapTiles> map_;
  std::mutex delete_mu_;  ///< DeleteSession checks + delete
  std::mutex streams_mu_;
  int streams_ = 0;  ///< long-lived streams running
};

}  // namespace vlma::server
