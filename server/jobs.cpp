#include "server/jobs.h"

#include <algorithm>
#include <cmath>
#include <set>

#include "core/se3.h"
#include "server/convert.h"
#include "server/ingest.h"

namespace vlma::server {
namespace {

using SteadyClock = std::chrono::steady_clock;
constexpr size_t kPerJob = 64;       ///< events kept per job
constexpr size_t kMaxJobs = 256;     ///< jobs with events kept

std::int64_t NowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

std::string JobName(std::int64_t id) { return "job " + std::to_string(id); }

bool NeedsImages(Method m) { return m == Method::kVlma || m == Method::kVlmaRigid || m == Method::kVma; }

/// Figures the API reports that AlignInArchive does not compute.
void AddSplineFigures(const AlignmentResult& r, AlignmentQuality* q) {
  double sum = 0;
  for (const auto& m : r.relative) {
    const double deg = RotationAngleDeg(r.spline.Evaluate(m.target_time).inverse() * m.T_ref_target);
    sum += deg * deg;
  }
  q->figures["spline.rotation_rms_deg"] = r.relative.empty() ? 0.0 : std::sqrt(sum / static_cast<double>(r.relative.size()));
  q->figures["spline.converged"] = r.spline_summary.converged ? 1.0 : 0.0;
  q->figures["spline.knot_spacing_s"] = std::isfinite(r.spline_summary.knot_spacing_s) ? r.spline_summary.knot_spacing_s : 0.0;
}

std::string Summary(const ArchiveAlignment& a) {
  std::string refs;
  for (std::int64_t id : a.references) refs += (refs.empty() ? "" : ", ") + std::to_string(id);
  if (a.record.state == AlignmentState::kAligned) {
    return "aligned with " + std::to_string(a.record.quality.num_relative_poses) + " relative poses against session(s) " +
           refs;
  }
  return "no overlap: " + a.record.message;
}

}  // namespace

// ---------------------------------------------------------------- options

Status JobOptions::Validate() const {
  if (workers < 1 || workers > 64) return InvalidArgument("JobOptions.workers must be in [1, 64]");
  if (queue_capacity < 1) return InvalidArgument("JobOptions.queue_capacity must be >= 1");
  if (progress_interval.count() < 0) return InvalidArgument("JobOptions.progress_interval must be >= 0");
  if (detect_changes) VLMA_RETURN_IF_ERROR(changes.Validate().WithContext("JobOptions.changes"));
  return pipeline.Validate().WithContext("JobOptions.pipeline");
}

// ---------------------------------------------------------------- hub

std::uint64_t JobHub::Sequence() const {
  std::lock_guard lock(mu_);
  return seq_;
}

void JobHub::Publish(std::int64_t job_id, const v1::JobEvent& event) {
  {
    std::lock_guard lock(mu_);
    auto& q = events_[job_id];
    q.push_back({++seq_, event});
    if (q.size() > kPerJob) q.pop_front();
    if (events_.size() > kMaxJobs) {
      // Forget the job whose newest event is oldest (finished long ago, normally).
      auto oldest = events_.begin();
      for (auto it = events_.begin(); it != events_.end(); ++it) {
        if (it->second.back().seq < oldest->second.back().seq) oldest = it;
      }
      events_.erase(oldest);
    }
  }
  cv_.notify_all();
}

std::vector<JobHub::Event> JobHub::Wait(std::int64_t job_id, std::uint64_t after,
                                        std::chrono::milliseconds timeout) const {
  std::unique_lock lock(mu_);
  const auto has_new = [&] {
    auto it = events_.find(job_id);
    return it != events_.end() && !it->second.empty() && it->second.back().seq > after;
  };
  cv_.wait_for(lock, timeout, has_new);
  std::vector<Event> out;
  auto it = events_.find(job_id);
  if (it == events_.end()) return out;
  for (const Event& e : it->second) {
    if (e.seq > after) out.push_back(e);
  }
  return out;
}

// ---------------------------------------------------------------- runner set-up

JobRunner::JobRunner(Archive* archive, JobOptions options) : archive_(archive), options_(std::move(options)) {}

Result<std::unique_ptr<JobRunner>> JobRunner::Start(Archive* archive, JobOptions options) {
  if (!archive) return InvalidArgument("JobRunner needs an archive");
  VLMA_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<JobRunner> r(new JobRunner(archive, std::move(options)));
  VLMA_RETURN_IF_ERROR(archive->MarkRunningJobsInterrupted().status());
  JobFilter queued;
  queued.state = JobState::kQueued;
  VLMA_ASSIGN_OR_RETURN(const std::vector<JobRecord> jobs, archive->ListJobs(queued));
  for (const JobRecord& j : jobs) VLMA_RETURN_IF_ERROR(r->Enqueue(j.id, true));
  for (int i = 0; i < r->options_.workers; ++i) r->workers_.emplace_back([p = r.get()] { p->Work(); });
  return r;
}

JobRunner::~JobRunner() { Stop(); }

void JobRunner::Stop() {
  {
    std::lock_guard lock(mu_);
    if (stopping_ && workers_.empty()) return;
    stopping_ = true;
    for (auto& [id, r] : running_) r.cancel->store(true);
  }
  cv_.notify_all();
  for (auto& t : workers_) {
    if (t.joinable()) t.join();
  }
  workers_.clear();
  // Jobs stopped by the shutdown are still "running" in the archive.
  (void)archive_->MarkRunningJobsInterrupted();
}

size_t JobRunner::queued() const {
  std::lock_guard lock(mu_);
  return queue_.size();
}

size_t JobRunner::running() const {
  std::lock_guard lock(mu_);
  return running_.size();
}

Status JobRunner::Enqueue(std::int64_t job_id, bool force) {
  {
    std::lock_guard lock(mu_);
    if (!force && queue_.size() >= options_.queue_capacity) {
      return ResourceExhausted("the job queue is full (" + std::to_string(queue_.size()) + " jobs queued); retry later");
    }
    queue_.push_back(job_id);
  }
  cv_.notify_one();
  return Status::Ok();
}

void JobRunner::PublishRecord(const JobRecord& job, const std::string& message) {
  v1::JobEvent e;
  *e.mutable_job() = ToProto(job);
  e.set_stage(job.stage);
  e.set_percent(job.percent);
  e.set_message(message.empty() ? job.message : message);
  *e.mutable_time() = TimestampFromNs(NowNs());
  hub_.Publish(job.id, e);
}

// ---------------------------------------------------------------- submit

Result<PipelineOptions> JobRunner::Resolve(const v1::AlignSessionRequest& params) const {
  PipelineOptions p = options_.pipeline;
  const std::string method = params.method().empty() ? "vlma" : params.method();
  Result<Method> m = ParseMethod(method);
  if (!m.ok()) {
    return InvalidArgument("method '" + method + "' is unknown (expected vlma, vlma-rigid, vma, lma or gicp)");
  }
  p.method = *m;
  const v1::AlignOptions& o = params.options();
  if (o.has_scancontext_filter()) p.scancontext_filter = o.scancontext_filter();
  if (o.has_geometric_verification()) p.geometric_verification = o.geometric_verification();
  if (o.has_lidar_retrieval()) p.lidar_retrieval = o.lidar_retrieval();
  VLMA_RETURN_IF_ERROR(p.Validate().WithContext("options"));
  return p;
}

Result<JobRecord> JobRunner::Submit(const v1::AlignSessionRequest& request) {
  if (request.session_id() <= 0) return InvalidArgument("session_id is required (> 0)");
  const std::int64_t sid = request.session_id();
  const std::string sname = "session " + std::to_string(sid);
  VLMA_ASSIGN_OR_RETURN(const SessionRecord session, archive_->GetSession(sid));
  VLMA_ASSIGN_OR_RETURN(const AssetRecord asset, archive_->GetAsset(session.asset_id));
  if (asset.frame_session_id == sid) {
    return FailedPrecondition(sname + " is the root of asset '" + asset.name +
                              "' (it defines the asset frame); there is nothing to align it to");
  }
  v1::AlignSessionRequest params = request;
  params.set_session_id(0);
  if (params.method().empty()) params.set_method("vlma");
  VLMA_ASSIGN_OR_RETURN(const PipelineOptions pipeline, Resolve(params));
  params.set_method(MethodName(pipeline.method));
  if (NeedsImages(pipeline.method) && !session.has_calibration) {
    return FailedPrecondition(sname + " has no camera calibration/images; method '" + params.method() +
                              "' needs them (use method lma)");
  }
  if (params.options().reference_session_ids_size() > 0) {
    VLMA_ASSIGN_OR_RETURN(const std::vector<SessionRecord> all, archive_->ListSessions(asset.id));
    std::set<std::int64_t> placed;
    for (const auto& s : all) {
      if (s.id != sid && (s.alignment_state == AlignmentState::kRoot || s.alignment_state == AlignmentState::kAligned)) {
        placed.insert(s.id);
      }
    }
    for (std::int64_t ref : params.options().reference_session_ids()) {
      const std::string rname = "reference session " + std::to_string(ref);
      if (ref == sid) return InvalidArgument("options.reference_session_ids: a session cannot be its own reference");
      VLMA_ASSIGN_OR_RETURN(const SessionRecord r, archive_->GetSession(ref));
      if (r.asset_id != asset.id) return InvalidArgument("options.reference_session_ids: " + rname + " belongs to another asset");
      if (!placed.count(ref)) {
        return FailedPrecondition("options.reference_session_ids: " + rname + " is " +
                                  AlignmentStateName(r.alignment_state) + ", not root or aligned");
      }
    }
  }
  if (const std::int64_t ref = params.options().changes_reference_session_id(); ref != 0) {
    const std::string rname = "options.changes_reference_session_id: session " + std::to_string(ref);
    if (ref < 0 || ref == sid) return InvalidArgument(rname + " cannot be the session itself or negative");
    VLMA_ASSIGN_OR_RETURN(const SessionRecord r, archive_->GetSession(ref));
    if (r.asset_id != asset.id) return InvalidArgument(rname + " belongs to another asset");
    if (r.alignment_state != AlignmentState::kRoot && r.alignment_state != AlignmentState::kAligned) {
      return FailedPrecondition(rname + " is " + AlignmentStateName(r.alignment_state) + ", not root or aligned");
    }
  }
  const std::string json = AlignParamsToJson(params);

  std::lock_guard submit(mu_submit_);
  JobFilter mine;
  mine.session_id = sid;
  VLMA_ASSIGN_OR_RETURN(const std::vector<JobRecord> jobs, archive_->ListJobs(mine));
  for (const JobRecord& j : jobs) {
    if (j.state == JobState::kQueued || j.state == JobState::kRunning) {
      if (j.params == json) return j;  // the same request again: idempotent
      return FailedPrecondition(sname + " already has " + JobName(j.id) + " " + JobStateName(j.state) +
                                " with other parameters; cancel it first");
    }
  }
  {
    std::lock_guard lock(mu_);
    if (queue_.size() >= options_.queue_capacity) {
      return ResourceExhausted("the job queue is full (" + std::to_string(queue_.size()) + " jobs queued); retry later");
    }
  }
  VLMA_ASSIGN_OR_RETURN(const std::int64_t id, archive_->CreateJob("align", sid, json));
  VLMA_RETURN_IF_ERROR(Enqueue(id, true));
  VLMA_ASSIGN_OR_RETURN(const JobRecord j, archive_->GetJob(id));
  PublishRecord(j, "queued");
  return j;
}

// ---------------------------------------------------------------- cancel

Result<JobRecord> JobRunner::Cancel(std::int64_t job_id, std::chrono::milliseconds wait) {
  VLMA_ASSIGN_OR_RETURN(JobRecord job, archive_->GetJob(job_id));
  if (IsTerminal(job.state)) {
    return FailedPrecondition(JobName(job_id) + " is already " + JobStateName(job.state));
  }
  if (job.state == JobState::kQueued) {
    Status s = archive_->FinishJob(job_id, JobState::kCancelled, "cancelled by CancelJob while queued");
    if (s.ok()) {
      {
        std::lock_guard lock(mu_);
        queue_.erase(std::remove(queue_.begin(), queue_.end(), job_id), queue_.end());
      }
      VLMA_ASSIGN_OR_RETURN(job, archive_->GetJob(job_id));
      PublishRecord(job, "cancelled");
      return job;
    }
    // A worker started it meanwhile: cancel the running job below.
    VLMA_ASSIGN_OR_RETURN(job, archive_->GetJob(job_id));
    if (IsTerminal(job.state)) return FailedPrecondition(JobName(job_id) + " is already " + JobStateName(job.state));
  }
  {
    std::unique_lock lock(mu_);
    auto it = running_.find(job_id);
    if (it != running_.end()) {
      it->second.by_user = true;
      it->second.cancel->store(true);
    }
    done_cv_.wait_for(lock, wait, [&] { return running_.count(job_id) == 0; });
  }
  return archive_->GetJob(job_id);
}

// ---------------------------------------------------------------- workers

void JobRunner::Work() {
  for (;;) {
    std::int64_t id = 0;
    {
      std::unique_lock lock(mu_);
      cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      id = queue_.front();
      queue_.pop_front();
    }
    Run(id);
  }
}

void JobRunner::Run(std::int64_t job_id) {
  auto cancel = std::make_shared<std::atomic<bool>>(false);
  {
    std::lock_guard lock(mu_);
    if (stopping_) return;
    // Registered before StartJob so that CancelJob always finds a started job.
    running_[job_id] = Running{cancel, false};
  }
  const auto unregister = [&] {
    {
      std::lock_guard lock(mu_);
      running_.erase(job_id);
    }
    done_cv_.notify_all();
  };
  if (!archive_->StartJob(job_id).ok()) {  // cancelled or deleted while queued
    unregister();
    return;
  }
  Result<JobRecord> started = archive_->GetJob(job_id);
  if (!started.ok()) {
    unregister();
    return;
  }
  JobRecord job = *started;
  PublishRecord(job, "started");

  const auto finish = [&](JobState state, const std::string& message) {
    (void)archive_->FinishJob(job_id, state, message);
    unregister();
    if (auto done = archive_->GetJob(job_id); done.ok()) PublishRecord(*done, message);
  };
  Result<v1::AlignSessionRequest> params = AlignParamsFromJson(job.params, job_id);
  Result<PipelineOptions> pipeline = params.ok() ? Resolve(*params) : Result<PipelineOptions>(params.status());
  if (!pipeline.ok()) {
    finish(JobState::kFailed, pipeline.status().ToString());
    return;
  }

  // Progress: throttled archive writes + events; the engine may call from several threads.
  std::mutex progress_mu;
  SteadyClock::time_point last{};
  std::string last_stage;
  const PipelineProgress progress = [&](const std::string& stage, double fraction) {
    std::lock_guard lock(progress_mu);
    const auto now = SteadyClock::now();
    if (stage == last_stage && now - last < options_.progress_interval) return;
    last = now;
    last_stage = stage;
    const double percent = std::clamp(fraction, 0.0, 1.0) * 100.0;
    job.stage = stage;
    job.percent = percent;
    (void)archive_->UpdateJobProgress(job_id, stage, percent);
    PublishRecord(job, stage);
  };
  ArchiveAlignOptions align;
  align.pipeline = *pipeline;
  align.reference_session_ids.assign(params->options().reference_session_ids().begin(),
                                     params->options().reference_session_ids().end());
  Result<ArchiveAlignment> result = AlignInArchive(*archive_, job.session_id, align, progress, cancel.get());

  bool by_user = false;
  {
    std::lock_guard lock(mu_);
    by_user = running_[job_id].by_user;
    if (stopping_ && !by_user && cancel->load()) {
      // Server shutdown: leave the job running in the archive; Stop() marks it interrupted.
      running_.erase(job_id);
      done_cv_.notify_all();
      return;
    }
  }
  if (!result.ok()) {
    if (result.status().code() == StatusCode::kCancelled && by_user) {
      finish(JobState::kCancelled, "cancelled by CancelJob");
      return;
    }
    const std::string message = result.status().ToString();
    if (auto s = archive_->GetSession(job.session_id); s.ok() && s->alignment_state != AlignmentState::kAligned) {
      AlignmentRecord failed;
      failed.state = AlignmentState::kFailed;
      failed.message = message;
      failed.method = params->method();
      failed.job_id = job_id;
      (void)archive_->StoreAlignment(job.session_id, failed);
    }
    finish(JobState::kFailed, message);
    return;
  }
  if (by_user) {  // cancelled after the engine's last check: do not store
    finish(JobState::kCancelled, "cancelled by CancelJob");
    return;
  }
  AddSplineFigures(result->result, &result->record.quality);
  result->record.job_id = job_id;
  Status stored = archive_->StoreAlignment(job.session_id, result->record);
  if (!stored.ok()) {
    finish(JobState::kFailed, stored.WithContext("storing the alignment").ToString());
    return;
  }
  std::string summary = Summary(*result);
  if (options_.detect_changes && result->record.state == AlignmentState::kAligned) {
    progress("changes", 0.0);
    const changes::ChangeProgress change_progress = [&](const std::string& stage, double f) {
      progress("changes", f);
      (void)stage;
    };
    Result<ArchiveChangeResult> changed =
        DetectChangesInArchive(*archive_, job.session_id, params->options().changes_reference_session_id(),
                               options_.changes, job_id, change_progress, cancel.get());
    // The alignment is stored: whatever happens to change detection, the job succeeded.
    summary += changed.ok() ? "; changes: " + changed->message
                            : "; change detection failed (no change report stored): " + changed.status().ToString();
  }
  finish(JobState::kSucceeded, summary);
}

}  // namespace vlma::server
