#include "client/remote.h"

#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <optional>
#include <thread>

#include "client/bag_commands.h"
#include "client/checksums.h"
#include "client/format.h"
#include "client/progress.h"
#include "client/remote_channel.h"
#include "client/upload_archive.h"
#include "vlma/v1/vlma.grpc.pb.h"

namespace vlma::cli {
namespace {

namespace fs = std::filesystem;
namespace v1 = ::vlma::v1;

constexpr std::size_t kChunkBytes = 1 << 20;  // upload chunks: at most 1 MiB
constexpr int kMaxRetries = 6;                // per chunk, backoff 0.5, 1, 2, 4, 8, 8 s

bool Retryable(grpc::StatusCode c) {
  return c == grpc::StatusCode::UNAVAILABLE || c == grpc::StatusCode::DEADLINE_EXCEEDED ||
         c == grpc::StatusCode::ABORTED;
}

int BackoffMs(int attempt) { return 500 << std::min(attempt, 4); }

void Backoff(int attempt) { std::this_thread::sleep_for(std::chrono::milliseconds(BackoffMs(attempt))); }

std::string Seconds(double s) { return FormatFixed(s, s < 10 ? 1 : 0) + " s"; }

double TsSeconds(const google::protobuf::Timestamp& t) { return static_cast<double>(t.seconds()) + t.nanos() * 1e-9; }

std::string StateName(v1::SessionState s) { return ShortEnumName(v1::SessionState_Name(s), "SESSION_STATE_"); }
std::string StateName(v1::JobState s) { return ShortEnumName(v1::JobState_Name(s), "JOB_STATE_"); }
std::string StateName(v1::UploadState s) { return ShortEnumName(v1::UploadState_Name(s), "UPLOAD_STATE_"); }

bool Final(v1::JobState s) {
  return s == v1::JOB_STATE_SUCCEEDED || s == v1::JOB_STATE_FAILED || s == v1::JOB_STATE_CANCELLED ||
         s == v1::JOB_STATE_INTERRUPTED;
}

double YawDeg(const v1::Pose& p) {
  const double siny = 2 * (p.qw() * p.qz() + p.qx() * p.qy());
  const double cosy = 1 - 2 * (p.qy() * p.qy() + p.qz() * p.qz());
  return std::atan2(siny, cosy) * 180.0 / M_PI;
}

std::string IdOrDash(std::int64_t id) { return id > 0 ? std::to_string(id) : "-"; }

Status WriteFileAtomic(const std::string& path, const std::string& bytes) {
  const std::string tmp = path + ".part";
  {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    if (!f) return InvalidArgument("cannot write " + tmp);
    f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    if (!f.flush()) return InvalidArgument("cannot write " + tmp);
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) return InvalidArgument("cannot rename " + tmp + " to " + path + ": " + ec.message());
  return Status::Ok();
}

// ------------------------------------------------------------------------------------
// Listing commands

int AssetsCommand(Remote& r) {
  v1::ListAssetsResponse all;
  if (grpc::Status s = ListAll(r, &Stub::ListAssets, v1::ListAssetsRequest(), &all); !s.ok()) {
    return r.Report("ListAssets", s);
  }
  if (r.opts().json) return PrintJson(all);
  Table t({{"NAME"}, {"SESSIONS", true}, {"ROOT", true}, {"CREATED"}, {"DISPLAY NAME"}});
  for (const v1::Asset& a : all.assets()) {
    t.AddRow({a.name(), std::to_string(a.session_count()), IdOrDash(a.root_session_id()), Ts(a.create_time()),
              a.display_name()});
  }
  return PrintTable(t, "no assets (create one: vlma create-asset NAME)");
}

int CreateAssetCommand(Remote& r, const CreateAssetArgs* a) {
  v1::CreateAssetRequest req;
  req.set_name(a->name);
  req.set_display_name(a->display_name);
  req.set_description(a->description);
  v1::Asset asset;
  if (grpc::Status s = r.Call(&Stub::CreateAsset, req, &asset); !s.ok()) return r.Report("CreateAsset", s);
  if (r.opts().json) return PrintJson(asset);
  std::cout << "created asset " << Printable(asset.name()) << "\n";
  return kExitOk;
}

int SessionsCommand(Remote& r, const SessionsArgs* a) {
  v1::ListSessionsRequest req;
  req.set_asset(a->asset);
  v1::ListSessionsResponse all;
  if (grpc::Status s = ListAll(r, &Stub::ListSessions, req, &all); !s.ok()) return r.Report("ListSessions", s);
  if (r.opts().json) return PrintJson(all);
  Table t({{"ID", true}, {"NAME"}, {"CAPTURED"}, {"STATE"}, {"POSES", true}, {"IMAGES", true}, {"SCANS", true},
           {"SIZE", true}, {"JOB", true}, {"MESSAGE"}});
  for (const v1::Session& s : all.sessions()) {
    t.AddRow({std::to_string(s.session_id()), s.name(), Ts(s.capture_time()), StateName(s.state()),
              std::to_string(s.pose_count()), std::to_string(s.image_count()), std::to_string(s.scan_count()),
              FormatBytes(static_cast<std::uint64_t>(std::max<std::int64_t>(0, s.size_bytes()))),
              IdOrDash(s.alignment_job_id()), s.message()});
  }
  return PrintTable(t, "asset " + a->asset + " has no sessions (add one: vlma upload DIR --asset " + a->asset + ")");
}

std::string JobDuration(const v1::Job& j) {
  if (!j.has_start_time()) return "-";
  const double end = j.has_end_time()
                         ? TsSeconds(j.end_time())
                         : std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  return FormatDuration(end - TsSeconds(j.start_time()));
}

int JobsCommand(Remote& r, const JobsArgs* a) {
  v1::ListJobsRequest req;
  req.set_session_id(a->session_id);
  v1::ListJobsResponse all;
  if (grpc::Status s = ListAll(r, &Stub::ListJobs, req, &all); !s.ok()) return r.Report("ListJobs", s);
  if (r.opts().json) return PrintJson(all);
  Table t({{"ID", true}, {"SESSION", true}, {"METHOD"}, {"STATE"}, {"STAGE"}, {"%", true}, {"CREATED"},
           {"DURATION", true}, {"MESSAGE"}});
  for (const v1::Job& j : all.jobs()) {
    t.AddRow({std::to_string(j.job_id()), std::to_string(j.session_id()), j.method(), StateName(j.state()), j.stage(),
              FormatFixed(j.percent(), 0), Ts(j.create_time()), JobDuration(j), j.message()});
  }
  return PrintTable(t, a->session_id ? "no jobs for session " + std::to_string(a->session_id) : "no jobs");
}

int ObservationsTable(Remote& r, const HistoryArgs& a) {
  v1::FindObservationsRequest req;
  req.set_asset(a.asset);
  req.set_x(a.at->x);
  req.set_y(a.at->y);
  req.set_z(a.at->z);
  req.set_radius_m(a.radius_m);
  req.set_max_sessions(a.max_sessions);
  v1::FindObservationsResponse resp;
  if (grpc::Status s = r.Call(&Stub::FindObservations, req, &resp); !s.ok()) return r.Report("FindObservations", s);
  if (r.opts().json) return PrintJson(resp);
  Table t({{"SESSION", true}, {"NAME"}, {"CAPTURED"}, {"KEYFRAME (s)", true}, {"DIST m", true}, {"IN VIEW"},
           {"X", true}, {"Y", true}, {"Z", true}, {"QX", true}, {"QY", true}, {"QZ", true}, {"QW", true}});
  for (const v1::Observation& o : resp.observations()) {
    const v1::Pose& p = o.t_asset_camera();
    t.AddRow({std::to_string(o.session_id()), o.session_name(), Ts(o.capture_time()), FormatStamp(o.stamp_ns()),
              FormatFixed(o.distance_m(), 2), o.in_camera_view() ? "yes" : "no", FormatFixed(p.x(), 3),
              FormatFixed(p.y(), 3), FormatFixed(p.z(), 3), FormatFixed(p.qx(), 4), FormatFixed(p.qy(), 4),
              FormatFixed(p.qz(), 4), FormatFixed(p.qw(), 4)});
  }
  const std::string where = "(" + FormatFixed(a.at->x, 2) + ", " + FormatFixed(a.at->y, 2) + ", " +
                            FormatFixed(a.at->z, 2) + ")";
  return PrintTable(t, "no aligned session of " + a.asset + " has a keyframe within " + FormatFixed(a.radius_m, 2) +
                           " m of " + where);
}

int HistoryTable(Remote& r, const HistoryArgs& a) {
  v1::GetAssetHistoryRequest req;
  req.set_asset(a.asset);
  v1::AssetHistory h;
  if (grpc::Status s = r.Call(&Stub::GetAssetHistory, req, &h); !s.ok()) return r.Report("GetAssetHistory", s);
  if (r.opts().json) return PrintJson(h);
  Table t({{"SESSION", true}, {"NAME"}, {"CAPTURED"}, {"STATE"}, {"X", true}, {"Y", true}, {"Z", true},
           {"YAW deg", true}, {"MAX DEV m", true}, {"SUPPORTED %", true}, {"SIGMA m", true}, {"MAX SIGMA m", true},
           {"SIGMA deg", true}, {"JOB", true}});
  for (const v1::HistoryEntry& e : h.entries()) {
    std::vector<std::string> row = {std::to_string(e.session_id()), e.session_name(), Ts(e.capture_time()),
                                    StateName(e.state())};
    if (e.has_t_asset_session()) {
      const v1::Pose& p = e.t_asset_session();
      for (const double v : {p.x(), p.y(), p.z()}) row.push_back(FormatFixed(v, 3));
      row.push_back(FormatFixed(YawDeg(p), 2));
      row.push_back(FormatFixed(e.max_deviation_m(), 3));
      row.push_back(FormatFixed(100.0 * e.supported_fraction(), 1));
      const bool known = e.max_sigma_m() > 0 || e.state() == v1::SESSION_STATE_ROOT;
      row.push_back(known ? FormatFixed(e.median_sigma_m(), 3) : "-");
      row.push_back(known ? FormatFixed(e.max_sigma_m(), 3) : "-");
      row.push_back(known ? FormatFixed(e.median_sigma_deg(), 3) : "-");
    } else {
      row.insert(row.end(), 9, "-");
    }
    row.push_back(IdOrDash(e.alignment_job_id()));
    t.AddRow(std::move(row));
  }
  return PrintTable(t, "asset " + a.asset + " has no sessions");
}

int HistoryCommand(Remote& r, const HistoryArgs* a) {
  return a->at ? ObservationsTable(r, *a) : HistoryTable(r, *a);
}

// ------------------------------------------------------------------------------------
// export

int ExportTrajectory(Remote& r, const ExportArgs& a) {
  v1::ExportTrajectoryRequest req;
  req.set_session_id(a.session_id);
  req.set_frame(a.frame);
  req.set_format("tum");
  req.set_with_covariance(a.with_covariance);
  v1::ExportTrajectoryResponse resp;
  if (grpc::Status s = r.Call(&Stub::ExportTrajectory, req, &resp); !s.ok()) return r.Report("ExportTrajectory", s);
  if (a.out == "-") {
    if (r.opts().json) return PrintJson(resp);
    std::cout << resp.text();
    return kExitOk;
  }
  if (Status st = WriteFileAtomic(a.out, resp.text()); !st.ok()) return Fail(st.message(), kExitUsage);
  const std::string covariance = CovariancePath(a.out);
  if (a.with_covariance) {
    if (Status st = WriteFileAtomic(covariance, resp.covariance_csv()); !st.ok()) return Fail(st.message(), kExitUsage);
  }
  if (r.opts().json) return PrintJson(resp);
  std::cout << "wrote " << a.out << ": " << resp.samples_size() << " poses of session " << a.session_id
            << ", frame " << resp.frame() << " (" << resp.format() << ")\n";
  if (a.with_covariance) std::cout << "wrote " << covariance << ": " << resp.uncertainty_size() << " pose covariances\n";
  return kExitOk;
}

/// Streams the map into `tmp`; fills `summary` (offset 0, total_bytes, point_count).
grpc::Status ReceiveMap(Remote& r, const ExportArgs& a, std::ofstream& file, v1::MapChunk* summary) {
  v1::ExportMapRequest req;
  req.set_session_id(a.session_id);
  req.set_frame(a.frame);
  req.set_voxel_m(a.voxel_m);
  grpc::ClientContext ctx;  // no deadline: a map of a long session takes a while
  r.Authorize(ctx);
  auto reader = r.stub().ExportMap(&ctx, req);
  std::optional<TransferProgress> progress;
  v1::MapChunk chunk;
  std::int64_t written = 0;
  while (reader->Read(&chunk)) {
    if (!progress) {
      summary->set_point_count(chunk.point_count());
      progress.emplace("map", static_cast<std::uint64_t>(std::max<std::int64_t>(0, chunk.total_bytes())), 0,
                       StderrIsTerminal());
    }
    if (chunk.offset() != written) {
      ctx.TryCancel();
      reader->Finish();
      return {grpc::StatusCode::DATA_LOSS, "map chunk at offset " + std::to_string(chunk.offset()) +
                                               ", expected " + std::to_string(written)};
    }
    file.write(chunk.data().data(), static_cast<std::streamsize>(chunk.data().size()));
    written += static_cast<std::int64_t>(chunk.data().size());
    progress->Update(static_cast<std::uint64_t>(written));
  }
  grpc::Status s = reader->Finish();
  if (progress) progress->Finish();
  summary->set_total_bytes(written);
  if (s.ok() && written == 0) return {grpc::StatusCode::DATA_LOSS, "the server sent an empty map"};
  return s;
}

int ExportMap(Remote& r, const ExportArgs& a) {
  const std::string tmp = a.out + ".part";
  std::ofstream file(tmp, std::ios::binary | std::ios::trunc);
  if (!file) return Fail("cannot write " + tmp, kExitUsage);
  v1::MapChunk summary;
  grpc::Status s = ReceiveMap(r, a, file, &summary);
  file.close();
  std::error_code ec;
  if (!s.ok()) {
    fs::remove(tmp, ec);
    return r.Report("ExportMap", s);
  }
  if (!file) return Fail("cannot write " + tmp, kExitUsage);
  fs::rename(tmp, a.out, ec);
  if (ec) return Fail("cannot rename " + tmp + " to " + a.out + ": " + ec.message(), kExitUsage);
  if (r.opts().json) return PrintJson(summary);
  std::cout << "wrote " << a.out << ": " << summary.point_count() << " points, "
            << FormatBytes(static_cast<std::uint64_t>(summary.total_bytes())) << ", frame " << a.frame << "\n";
  return kExitOk;
}

int ExportCommand(Remote& r, const ExportArgs* a) {
  return a->what == "map" ? ExportMap(r, *a) : ExportTrajectory(r, *a);
}

// ------------------------------------------------------------------------------------
// upload

class Uploader {
 public:
  Uploader(Remote& r, UploadArgs args) : r_(r), args_(std::move(args)), tty_(StderrIsTerminal()) {}
  int Run();

 private:
  int Prepare();
  int Begin();
  int Send();
  int Commit();
  int AwaitCommit(double timeout_s, bool* retry_commit);
  int PrintResult();
  grpc::Status SendChunk(std::int64_t offset, std::span<const char> data, std::int64_t* received);
  Result<std::uint64_t> SendOne(std::uint64_t offset, std::span<const char> data);
  void Note(const std::string& message);

  Remote& r_;
  UploadArgs args_;
  bool tty_;
  ArchiveSource source_;        // the folder's tar, or the bag converted on the fly
  bag::ImportSummary summary_;  // of a bag
  ArchiveDigest digest_;
  grpc::Status send_error_;  // the UploadChunk failure that stopped a send pass
  int stalls_ = 0;
  std::uint64_t sent_ = 0;  // bytes the server has, as last reported
  v1::Upload upload_;
  v1::Session session_;
  TransferProgress* progress_ = nullptr;
};

void Uploader::Note(const std::string& message) {
  if (progress_) progress_->Clear();
  std::cerr << "vlma: " << message << "\n";
}

int Uploader::Prepare() {
  if (args_.bag) {
    source_ = BagArchiveSource({args_.dir}, args_.import, &summary_);
  } else {
    if (Status st = CheckSessionFolder(args_.dir); !st.ok()) return Fail(st.message(), kExitUsage);
    source_ = FolderArchiveSource(args_.dir);
  }
  TransferProgress p(args_.bag ? "convert" : "checksum", source_.estimate, 0, tty_);
  auto digest = DigestArchive(source_, [&p](std::uint64_t done) { p.Update(done); });
  p.Finish();
  if (!digest.ok()) return Fail(digest.status().message(), kExitUsage);
  if (args_.bag) std::cerr << summary_.ToString();
  digest_ = *digest;
  return kExitOk;
}

int Uploader::Begin() {
  v1::BeginUploadRequest req;
  req.set_asset(args_.asset);
  req.set_session_name(args_.session_name);
  req.set_total_bytes(static_cast<std::int64_t>(digest_.bytes));
  req.set_sha256(digest_.sha256);
  if (grpc::Status s = r_.Call(&Stub::BeginUpload, req, &upload_); !s.ok()) return r_.Report("BeginUpload", s);
  if (upload_.state() == v1::UPLOAD_STATE_RECEIVING && upload_.received_bytes() > 0) {
    Note("resuming upload " + std::to_string(upload_.upload_id()) + " at " +
         FormatBytes(static_cast<std::uint64_t>(upload_.received_bytes())) + " of " + FormatBytes(digest_.bytes));
  }
  return kExitOk;
}

grpc::Status Uploader::SendChunk(std::int64_t offset, std::span<const char> data, std::int64_t* received) {
  v1::UploadChunkRequest req;
  req.set_upload_id(upload_.upload_id());
  req.set_offset(offset);
  req.set_data(data.data(), data.size());
  req.set_crc32(Crc32(data));
  grpc::Status s;
  for (int attempt = 0;; ++attempt) {
    v1::UploadChunkResponse resp;
    s = r_.Call(&Stub::UploadChunk, req, &resp);
    if (s.ok()) {
      *received = resp.received_bytes();
      return s;
    }
    if (s.error_code() == grpc::StatusCode::OUT_OF_RANGE) {  // the server has fewer bytes: ask where to go on
      v1::GetUploadRequest get;
      get.set_upload_id(upload_.upload_id());
      v1::Upload up;
      grpc::Status g = r_.Call(&Stub::GetUpload, get, &up);
      if (g.ok() && up.received_bytes() < offset) *received = up.received_bytes();
      return g.ok() && up.received_bytes() < offset ? g : s;
    }
    const bool retry = Retryable(s.error_code()) || s.error_code() == grpc::StatusCode::DATA_LOSS;
    if (!retry || attempt == kMaxRetries) return s;
    Note(r_.Describe("UploadChunk", s) + "; retrying in " + Seconds(BackoffMs(attempt) / 1000.0) + " (" +
         std::to_string(attempt + 1) + "/" + std::to_string(kMaxRetries) + ")");
    Backoff(attempt);
  }
}

/// One chunk for SendArchive: the offset the server wants next, or an error that stops the pass.
Result<std::uint64_t> Uploader::SendOne(std::uint64_t offset, std::span<const char> data) {
  std::int64_t received = 0;
  send_error_ = SendChunk(static_cast<std::int64_t>(offset), data, &received);
  if (!send_error_.ok()) return Status(StatusCode::kUnavailable, "UploadChunk failed");
  stalls_ = static_cast<std::uint64_t>(received) > offset ? 0 : stalls_ + 1;
  if (stalls_ > kMaxRetries) {
    send_error_ = grpc::Status(grpc::StatusCode::INTERNAL, "the server accepts no bytes at offset " + std::to_string(offset));
    return Status(StatusCode::kUnavailable, "UploadChunk made no progress");
  }
  sent_ = static_cast<std::uint64_t>(received);
  if (progress_) progress_->Update(sent_);
  return sent_;
}

int Uploader::Send() {
  const std::size_t chunk = upload_.max_chunk_bytes() > 0
                                ? std::min<std::size_t>(kChunkBytes, static_cast<std::size_t>(upload_.max_chunk_bytes()))
                                : kChunkBytes;
  const auto offset = static_cast<std::uint64_t>(upload_.received_bytes());
  sent_ = offset;
  TransferProgress p("upload", digest_.bytes, offset, tty_);
  progress_ = &p;
  const Status st = SendArchive(source_, digest_.bytes, offset, chunk,
                                [this](std::uint64_t at, std::span<const char> data) { return SendOne(at, data); });
  progress_ = nullptr;
  if (st.ok()) {
    p.Finish();
    return kExitOk;
  }
  p.Clear();
  if (send_error_.ok()) return Fail(st.message(), kExitUsage);  // the folder, not the server
  const int rc = r_.Report("UploadChunk", send_error_);
  std::cerr << "vlma: upload " << upload_.upload_id() << " stopped at " << FormatBytes(sent_) << " of "
            << FormatBytes(digest_.bytes) << "; run the same command again to resume it\n";
  return rc;
}

/// After a commit whose outcome is unknown: polls the upload until it leaves COMMITTING.
int Uploader::AwaitCommit(double timeout_s, bool* retry_commit) {
  *retry_commit = false;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(static_cast<long long>(timeout_s * 1000));
  v1::GetUploadRequest req;
  req.set_upload_id(upload_.upload_id());
  for (int failures = 0; std::chrono::steady_clock::now() < deadline;) {
    grpc::Status s = r_.Call(&Stub::GetUpload, req, &upload_);
    if (!s.ok()) {
      if (!Retryable(s.error_code()) || ++failures > kMaxRetries) return r_.Report("GetUpload", s);
      Backoff(std::min(failures, 4));
      continue;
    }
    failures = 0;
    switch (upload_.state()) {
      case v1::UPLOAD_STATE_COMMITTED: return kExitOk;
      case v1::UPLOAD_STATE_COMMITTING: std::this_thread::sleep_for(std::chrono::seconds(2)); break;
      case v1::UPLOAD_STATE_RECEIVING: *retry_commit = true; return kExitOk;
      default:
        return Fail("upload " + std::to_string(upload_.upload_id()) + " " + StateName(upload_.state()) + ": " +
                        upload_.message(), kExitServer);
    }
  }
  return Fail("upload " + std::to_string(upload_.upload_id()) + " is still committing; check later with: vlma sessions --asset " +
                  args_.asset, kExitServer);
}

int Uploader::Commit() {
  // Verifying, unpacking and ingesting take seconds per GB.
  const double timeout_s = 600 + 120 * static_cast<double>(digest_.bytes) / 1e9;
  if (tty_) std::cerr << "committing upload " << upload_.upload_id() << " (server verifies, unpacks, ingests)...\n";
  for (int attempt = 0; attempt <= kMaxRetries; ++attempt) {
    if (upload_.state() != v1::UPLOAD_STATE_COMMITTING) {
      v1::CommitUploadRequest req;
      req.set_upload_id(upload_.upload_id());
      grpc::Status s = r_.Call(&Stub::CommitUpload, req, &session_, timeout_s);
      if (s.ok()) return kExitOk;
      if (!Retryable(s.error_code())) return r_.Report("CommitUpload", s);
      Note(r_.Describe("CommitUpload", s) + "; checking the upload");
    }
    bool retry = false;
    if (int rc = AwaitCommit(timeout_s, &retry); rc != kExitOk) return rc;
    if (!retry) break;
    upload_.set_state(v1::UPLOAD_STATE_RECEIVING);
  }
  if (upload_.state() != v1::UPLOAD_STATE_COMMITTED) return Fail("could not commit the upload", kExitServer);
  v1::GetSessionRequest get;
  get.set_session_id(upload_.session_id());
  if (grpc::Status s = r_.Call(&Stub::GetSession, get, &session_); !s.ok()) return r_.Report("GetSession", s);
  return kExitOk;
}

int Uploader::PrintResult() {
  if (r_.opts().json) return PrintJson(session_);
  std::cout << "session " << session_.session_id() << " uploaded: asset " << session_.asset() << ", name "
            << Printable(session_.name()) << ", " << session_.pose_count() << " poses, " << session_.image_count()
            << " images, " << session_.scan_count() << " scans, "
            << FormatBytes(static_cast<std::uint64_t>(std::max<std::int64_t>(0, session_.size_bytes()))) << "\n";
  return kExitOk;
}

int Uploader::Run() {
  // Before the checksum pass (seconds per GB): the server is there and knows the asset.
  v1::GetAssetRequest get_asset;
  get_asset.set_name(args_.asset);
  v1::Asset asset;
  if (grpc::Status s = r_.Call(&Stub::GetAsset, get_asset, &asset); !s.ok()) return r_.Report("GetAsset", s);
  if (int rc = Prepare(); rc != kExitOk) return rc;
  if (int rc = Begin(); rc != kExitOk) return rc;
  if (upload_.state() == v1::UPLOAD_STATE_RECEIVING) {
    if (int rc = Send(); rc != kExitOk) return rc;
  } else if (upload_.state() != v1::UPLOAD_STATE_COMMITTING && upload_.state() != v1::UPLOAD_STATE_COMMITTED) {
    return Fail("BeginUpload returned upload " + std::to_string(upload_.upload_id()) + " in state " +
                    StateName(upload_.state()) + ": " + upload_.message(), kExitServer);
  }
  if (upload_.state() == v1::UPLOAD_STATE_COMMITTED) {
    v1::GetSessionRequest get;
    get.set_session_id(upload_.session_id());
    if (grpc::Status s = r_.Call(&Stub::GetSession, get, &session_); !s.ok()) return r_.Report("GetSession", s);
  } else if (int rc = Commit(); rc != kExitOk) {
    return rc;
  }
  return PrintResult();
}

int UploadCommand(Remote& r, const UploadArgs* a) {
  return Uploader(r, *a).Run();
}

// ------------------------------------------------------------------------------------
// align

/// Follows the job to a final state (reconnecting a few times if the stream breaks).
grpc::Status WatchToEnd(Remote& r, v1::Job* job) {
  JobProgress line(StderrIsTerminal());
  v1::WatchJobRequest req;
  req.set_job_id(job->job_id());
  grpc::Status s;
  for (int attempt = 0; attempt <= kMaxRetries; ++attempt) {
    grpc::ClientContext ctx;  // no deadline: jobs run for minutes
    r.Authorize(ctx);
    auto reader = r.stub().WatchJob(&ctx, req);
    v1::JobEvent ev;
    while (reader->Read(&ev)) {
      *job = ev.job();
      line.Update(job->job_id(), Printable(ev.stage().empty() ? job->stage() : ev.stage()), ev.percent(),
                  Printable(ev.message()));
    }
    s = reader->Finish();
    if (Final(job->state())) break;
    if (s.ok()) {  // the stream ended without a final event: ask once
      v1::GetJobRequest get;
      get.set_job_id(req.job_id());
      s = r.Call(&Stub::GetJob, get, job);
    }
    if (s.ok() && Final(job->state())) break;
    if (!s.ok() && !Retryable(s.error_code())) break;
    Backoff(attempt);
  }
  line.Finish();
  if (Final(job->state())) return grpc::Status::OK;
  return s.ok() ? grpc::Status(grpc::StatusCode::UNAVAILABLE, "the job did not finish while watched") : s;
}

std::string JoinIds(const v1::Alignment& al) {
  std::string out;
  for (const v1::RelativeTrajectory& rel : al.relative()) {
    out += (out.empty() ? "" : ", ") + std::to_string(rel.reference_session_id());
  }
  return out.empty() ? "-" : out;
}

/// The stored alignment of the job's session; a session without one (NOT_FOUND) gives an
/// Alignment holding only the session's state and message.
grpc::Status FetchAlignment(Remote& r, std::int64_t session_id, v1::Alignment* al) {
  v1::GetAlignmentRequest req;
  req.set_session_id(session_id);
  grpc::Status s = r.Call(&Stub::GetAlignment, req, al);
  if (s.error_code() != grpc::StatusCode::NOT_FOUND) return s;
  v1::GetSessionRequest get;
  get.set_session_id(session_id);
  v1::Session session;
  if (grpc::Status g = r.Call(&Stub::GetSession, get, &session); !g.ok()) return g;
  al->Clear();
  al->set_session_id(session_id);
  al->set_state(session.state());
  al->set_message(session.message());
  return grpc::Status::OK;
}

int ReportAlignment(Remote& r, const v1::Job& job) {
  v1::Alignment al;
  if (grpc::Status s = FetchAlignment(r, job.session_id(), &al); !s.ok()) return r.Report("GetAlignment", s);
  const int rc = al.state() == v1::SESSION_STATE_NO_OVERLAP ? kExitNoOverlap
                 : al.state() == v1::SESSION_STATE_FAILED   ? kExitServer
                                                            : kExitOk;
  if (r.opts().json) {
    PrintJson(al);
    return rc;
  }
  std::cout << "job " << job.job_id() << " succeeded (" << job.method() << ", " << JobDuration(job) << ")\n";
  std::cout << "session " << job.session_id() << ": " << StateName(al.state());
  if (al.state() == v1::SESSION_STATE_ALIGNED || al.state() == v1::SESSION_STATE_ROOT) {
    std::cout << ", " << al.quality().relative_poses() << " relative poses against session(s) " << JoinIds(al);
  } else if (!al.message().empty()) {
    std::cout << " - " << Printable(al.message());
  }
  std::cout << "\n";
  return rc;
}

int ReportJobEnd(Remote& r, const v1::Job& job) {
  if (job.state() == v1::JOB_STATE_SUCCEEDED) return ReportAlignment(r, job);
  const int rc = job.state() == v1::JOB_STATE_FAILED && job.error_code() != 0
                     ? ExitCodeFor(static_cast<grpc::StatusCode>(job.error_code()))
                     : kExitServer;
  if (r.opts().json) {
    PrintJson(job);
    return rc == kExitOk ? kExitServer : rc;
  }
  std::string why = job.message();
  if (job.error_code() != 0) why += std::string(" (") + CodeName(static_cast<grpc::StatusCode>(job.error_code())) + ")";
  Fail("job " + std::to_string(job.job_id()) + " " + StateName(job.state()) + (why.empty() ? "" : ": " + why), rc);
  return rc == kExitOk ? kExitServer : rc;
}

int AlignRemoteCommand(Remote& r, const AlignArgs* a) {
  v1::AlignSessionRequest req;
  req.set_session_id(a->session_id);
  req.set_method(a->method);
  if (a->no_scancontext) req.mutable_options()->set_scancontext_filter(false);
  if (a->no_verify) req.mutable_options()->set_geometric_verification(false);
  if (a->no_lidar_retrieval) req.mutable_options()->set_lidar_retrieval(false);
  for (const std::int64_t id : a->references) req.mutable_options()->add_reference_session_ids(id);
  v1::Job job;
  if (grpc::Status s = r.Call(&Stub::AlignSession, req, &job); !s.ok()) return r.Report("AlignSession", s);
  if (a->no_wait) {
    if (r.opts().json) return PrintJson(job);
    std::cout << "job " << job.job_id() << " " << StateName(job.state()) << ": session " << job.session_id()
              << ", method " << job.method() << " (follow it: vlma jobs --session " << job.session_id() << ")\n";
    return kExitOk;
  }
  if (grpc::Status s = WatchToEnd(r, &job); !s.ok()) return r.Report("WatchJob", s);
  return ReportJobEnd(r, job);
}

}  // namespace

int RunAssets(const RemoteOptions& opts) {
  Remote r(opts);
  return AssetsCommand(r);
}
int RunCreateAsset(const RemoteOptions& opts, const CreateAssetArgs& a) {
  Remote r(opts);
  return CreateAssetCommand(r, &a);
}
int RunSessions(const RemoteOptions& opts, const SessionsArgs& a) {
  Remote r(opts);
  return SessionsCommand(r, &a);
}
int RunJobs(const RemoteOptions& opts, const JobsArgs& a) {
  Remote r(opts);
  return JobsCommand(r, &a);
}
int RunHistory(const RemoteOptions& opts, const HistoryArgs& a) {
  Remote r(opts);
  return HistoryCommand(r, &a);
}
int RunExport(const RemoteOptions& opts, const ExportArgs& a) {
  Remote r(opts);
  return ExportCommand(r, &a);
}
int RunUpload(const RemoteOptions& opts, const UploadArgs& a) {
  Remote r(opts);
  return UploadCommand(r, &a);
}
int RunAlignRemote(const RemoteOptions& opts, const AlignArgs& a) {
  Remote r(opts);
  return AlignRemoteCommand(r, &a);
}

}  // namespace vlma::cli
