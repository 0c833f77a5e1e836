#include "server/change_flow.h"

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <limits>
#include <mutex>
#include <thread>

#include "server/convert.h"
#include "server/ingest.h"
#include "server/queries.h"

namespace vlma::server {
namespace {

using Clock = std::chrono::steady_clock;

std::string Name(std::int64_t id) { return "session " + std::to_string(id); }

bool Placed(const SessionRecord& s) {
  return s.alignment_state == AlignmentState::kRoot || s.alignment_state == AlignmentState::kAligned;
}

/// Sets `stop` when `cancel` is set or the deadline passes; stops with the object.
class Watchdog {
 public:
  Watchdog(std::atomic<bool>* stop, const std::atomic<bool>* cancel, double seconds)
      : thread_([this, stop, cancel, seconds] {
          const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
          std::unique_lock lock(mu_);
          while (!done_) {
            if (cancel && cancel->load()) {
              stop->store(true);
              return;
            }
            if (Clock::now() >= deadline) {
              expired_ = true;
              stop->store(true);
              return;
            }
            cv_.wait_for(lock, std::chrono::milliseconds(100));
          }
        }) {}
  ~Watchdog() {
    {
      std::lock_guard lock(mu_);
      done_ = true;
    }
    cv_.notify_all();
    thread_.join();
  }
  bool expired() {
    std::lock_guard lock(mu_);
    return expired_;
  }

 private:
  std::mutex mu_;
  std::condition_variable cv_;
  bool done_ = false, expired_ = false;
  std::thread thread_;
};

/// Lidar positions of a placed trajectory, every `step`-th.
std::vector<Eigen::Vector3d> Positions(const Trajectory& t, size_t step) {
  std::vector<Eigen::Vector3d> out;
  for (size_t i = 0; i < t.size(); i += step) out.push_back(t.poses[i].translation());
  return out;
}

double NearestDistance(const std::vector<Eigen::Vector3d>& a, const std::vector<Eigen::Vector3d>& b) {
  double best = std::numeric_limits<double>::infinity();
  for (const auto& p : a) {
    for (const auto& q : b) best = std::min(best, (p - q).squaredNorm());
  }
  return std::sqrt(best);
}

/// (target time, reference time) of the accepted matches of the target's alignment against
/// the reference (the engine's pass pairing).
std::vector<std::pair<TimeNs, TimeNs>> AcceptedMatches(Archive& archive, std::int64_t target, std::int64_t reference) {
  std::vector<std::pair<TimeNs, TimeNs>> out;
  Result<AlignmentRecord> a = archive.LoadAlignment(target);
  if (!a.ok()) return out;
  for (const StoredMatch& m : a->matches) {
    if (m.reference_session_id == reference && m.candidate.verdict == "accepted") {
      out.emplace_back(m.candidate.target_time, m.candidate.reference_time);
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<std::uint8_t> Thumbnail(Archive& archive, std::int64_t session_id, TimeNs stamp) {
  Result<KeyframeThumbnail> t = archive.LoadThumbnailNear(session_id, stamp);
  return t.ok() ? t->jpeg : std::vector<std::uint8_t>{};
}

}  // namespace

Status ArchiveChangeOptions::Validate() const {
  if (!(overlap_m > 0)) return InvalidArgument("changes overlap_m must be > 0");
  if (!(max_seconds > 0)) return InvalidArgument("changes max_seconds must be > 0");
  return engine.Validate();
}

Result<Trajectory> AssetLidarTrajectory(Archive& archive, const SessionRecord& session) {
  VLMA_ASSIGN_OR_RETURN(const std::optional<SE3Spline> spline, AssetSpline(archive, session));
  if (!spline) {
    return FailedPrecondition(Name(session.id) + " is not placed in the asset frame (state " +
                              AlignmentStateName(session.alignment_state) + ")");
  }
  VLMA_ASSIGN_OR_RETURN(Trajectory t, archive.LoadTrajectory(session.id));
  for (size_t i = 0; i < t.size(); ++i) t.poses[i] = spline->Evaluate(t.stamps[i]) * t.poses[i];
  return t;
}

/// The placement's per-pose covariance at `t`'s stamps; empty when the archive has none
/// (the root, rigid baselines, alignments stored before schema version 8): then that session
/// adds no registration term to the LoD.
std::vector<changes::Matrix6d> PlacementCovariance(Archive& archive, std::int64_t session_id, const Trajectory& t) {
  auto a = archive.LoadAlignment(session_id);
  if (!a.ok()) return {};
  return changes::CovariancesAt(a->T_asset_session_samples.stamps, a->covariance, t);
}

Result<std::int64_t> ChooseChangeReference(Archive& archive, const SessionRecord& session, double overlap_m) {
  VLMA_ASSIGN_OR_RETURN(const std::vector<SessionRecord> sessions, SessionsByCaptureTime(archive, session.asset_id));
  VLMA_ASSIGN_OR_RETURN(const Trajectory own, AssetLidarTrajectory(archive, session));
  const auto mine = Positions(own, std::max<size_t>(1, own.size() / 200));
  const auto at = std::find_if(sessions.begin(), sessions.end(), [&](const SessionRecord& s) { return s.id == session.id; });
  for (auto it = std::make_reverse_iterator(at); it != sessions.rend(); ++it) {
    if (!Placed(*it)) continue;
    VLMA_ASSIGN_OR_RETURN(const Trajectory other, AssetLidarTrajectory(archive, *it));
    if (NearestDistance(mine, Positions(other, std::max<size_t>(1, other.size() / 200))) <= overlap_m) return it->id;
  }
  return std::int64_t{0};
}

Result<ArchiveChangeResult> DetectChangesInArchive(Archive& archive, std::int64_t session_id, std::int64_t reference_id,
                                                   const ArchiveChangeOptions& options, std::int64_t job_id,
                                                   const changes::ChangeProgress& progress,
                                                   const std::atomic<bool>* cancel) {
  const auto t_start = Clock::now();
  VLMA_RETURN_IF_ERROR(options.Validate());
  VLMA_ASSIGN_OR_RETURN(const SessionRecord target, archive.GetSession(session_id));
  if (!Placed(target)) {
    return FailedPrecondition(Name(session_id) + " is not placed in the asset frame (state " +
                              AlignmentStateName(target.alignment_state) + "): align it first");
  }
  ArchiveChangeResult out;
  if (reference_id == 0) {
    VLMA_ASSIGN_OR_RETURN(reference_id, ChooseChangeReference(archive, target, options.overlap_m));
    if (reference_id == 0) {
      out.message = "no earlier placed session passes within " + std::to_string(options.overlap_m).substr(0, 4) +
                    " m of it: no change report";
      return out;
    }
  }
  if (reference_id == session_id) return InvalidArgument("a session's changes need another session as reference");
  VLMA_ASSIGN_OR_RETURN(const SessionRecord reference, archive.GetSession(reference_id));
  if (reference.asset_id != target.asset_id) {
    return InvalidArgument("reference " + Name(reference_id) + " belongs to another asset");
  }
  if (!Placed(reference)) {
    return InvalidArgument("reference " + Name(reference_id) + " is not placed in the asset frame (state " +
                           AlignmentStateName(reference.alignment_state) + ")");
  }
  VLMA_ASSIGN_OR_RETURN(const Session ref_session, ArchivedSession(archive, reference_id));
  VLMA_ASSIGN_OR_RETURN(const Session tgt_session, ArchivedSession(archive, session_id));
  VLMA_ASSIGN_OR_RETURN(Trajectory ref_traj, AssetLidarTrajectory(archive, reference));
  VLMA_ASSIGN_OR_RETURN(Trajectory tgt_traj, AssetLidarTrajectory(archive, target));
  // The registration term of the LoD: both placements' pose covariances (asset frame).
  std::vector<changes::Matrix6d> ref_cov = PlacementCovariance(archive, reference_id, ref_traj);
  std::vector<changes::Matrix6d> tgt_cov = PlacementCovariance(archive, session_id, tgt_traj);
  changes::ChangeSessionInput rin{&ref_session, std::move(ref_traj), std::move(ref_cov), {}};
  changes::ChangeSessionInput tin{&tgt_session, std::move(tgt_traj), std::move(tgt_cov),
                                  AcceptedMatches(archive, session_id, reference_id)};

  std::atomic<bool> stop{false};
  changes::ChangeOptions engine = options.engine;
  engine.cancel = &stop;
  Result<changes::ChangeReport> report = Cancelled("");
  bool expired = false;
  {
    Watchdog watchdog(&stop, cancel, options.max_seconds);
    report = changes::DetectChanges(rin, tin, engine, progress);
    expired = watchdog.expired();
  }
  if (!report.ok()) {
    if (report.status().code() == StatusCode::kCancelled && expired) {
      return ResourceExhausted("change detection took longer than " + std::to_string(options.max_seconds).substr(0, 5) +
                               " s (server option) and was stopped");
    }
    return report.status().WithContext("change detection against " + Name(reference_id));
  }
  NewChangeReport stored;
  stored.reference_session_id = reference_id;
  stored.job_id = job_id;
  stored.thumbnails.resize(report->changes.size());
  for (size_t i = 0; i < report->changes.size(); ++i) {
    stored.thumbnails[i].before_jpeg = Thumbnail(archive, reference_id, report->changes[i].reference_time);
    stored.thumbnails[i].after_jpeg = Thumbnail(archive, session_id, report->changes[i].target_time);
  }
  stored.report = std::move(report).value();
  VLMA_ASSIGN_OR_RETURN(out.report_id, archive.StoreChangeReport(session_id, stored));
  out.reference_session_id = reference_id;
  out.changes = stored.report.changes.size();
  out.cores = stored.report.cores.size();
  out.median_lod_m = stored.report.median_lod_m;
  out.seconds = std::chrono::duration<double>(Clock::now() - t_start).count();
  char line[200];
  std::snprintf(line, sizeof line, "%zu changes against session %lld (%zu cores compared, median LoD95 %.1f mm, %.1f s)",
                out.changes, static_cast<long long>(reference_id), out.cores, 1000 * out.median_lod_m, out.seconds);
  out.message = line;
  return out;
}

Result<changes::Timeline> TimelineInArchive(Archive& archive, std::int64_t asset_id, const Eigen::Vector3d& point,
                                            const changes::TimelineOptions& options,
                                            std::vector<SessionRecord>* sessions) {
  VLMA_RETURN_IF_ERROR(options.Validate());
  if (!point.allFinite()) return InvalidArgument("the timeline's point must be finite");
  VLMA_ASSIGN_OR_RETURN(const std::vector<SessionRecord> all, SessionsByCaptureTime(archive, asset_id));
  sessions->clear();
  std::vector<Session> loaded;
  std::vector<Trajectory> placed;
  for (const SessionRecord& s : all) {
    if (!Placed(s)) continue;
    VLMA_ASSIGN_OR_RETURN(Session session, ArchivedSession(archive, s.id));
    VLMA_ASSIGN_OR_RETURN(Trajectory t, AssetLidarTrajectory(archive, s));
    sessions->push_back(s);
    loaded.push_back(std::move(session));
    placed.push_back(std::move(t));
  }
  std::vector<changes::TimelineSessionInput> in;
  for (size_t i = 0; i < loaded.size(); ++i) {
    in.push_back({&loaded[i], placed[i], PlacementCovariance(archive, (*sessions)[i].id, placed[i]),
                  CaptureTimeNs((*sessions)[i])});
  }
  return changes::ComputeTimeline(in, point, options);
}

}  // namespace vlma::server
