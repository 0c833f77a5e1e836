#pragma once
/// Alignment jobs of vlma-server: a bounded queue, a pool of worker threads running
/// AlignInArchive (server/ingest.h), and an in-memory broadcaster of progress events for
/// WatchJob.
///
/// A job is an archive row (kind "align", params = AlignParamsToJson, server/convert.h)
/// following the archive's state machine. Worker: StartJob -> AlignInArchive (progress
/// written with UpdateJobProgress and published, at most once per progress_interval plus
/// every stage change) -> StoreAlignment (quality.figures gain "job_id" and "spline.*")
/// -> [change detection, when JobOptions::detect_changes] -> FinishJob(succeeded | failed |
/// cancelled). A failed job marks the session FAILED
/// unless it holds an earlier good alignment (kAligned), which is kept.
/// Cancel: a queued job is cancelled at once; a running one gets its cancel flag set and
/// ends CANCELLED at the engine's next check.
/// Start: MarkRunningJobsInterrupted(), then every queued job is queued again (beyond the
/// queue bound if need be). Stop (destructor): running jobs are stopped through their
/// cancel flag and left INTERRUPTED (AlignSession runs them again as new jobs), queued
/// ones stay queued for the next start.
/// Thread safety: every method may be called concurrently. Ownership: the Archive is the
/// caller's and must outlive the runner.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "align/pipeline.h"
#include "core/status.h"
#include "server/change_flow.h"
#include "storage/archive.h"
#include "vlma/v1/vlma.pb.h"

namespace vlma::server {

struct JobOptions {
  int workers = 1;                 ///< worker threads, [1, 64]
  size_t queue_capacity = 64;      ///< queued jobs beyond this: RESOURCE_EXHAUSTED, >= 1
  /// Progress is written to the archive and published at most this often (plus at every
  /// stage change), ms.
  std::chrono::milliseconds progress_interval{250};
  PipelineOptions pipeline;        ///< server defaults; AlignOptions override some fields
  /// After a successful alignment (kAligned), compute and store the session's changes
  /// (server/change_flow.h; stage "changes"). Their failure does not fail the job: it
  /// succeeds and its message says why no report was stored.
  bool detect_changes = false;
  ArchiveChangeOptions changes;
  Status Validate() const;
};

/// Recent events per job, for WatchJob. Sequence numbers are global and increase by one
/// per Publish, so a watcher that took Sequence() before reading the archive misses no
/// event published after it.
class JobHub {
 public:
  struct Event {
    std::uint64_t seq = 0;
    v1::JobEvent event;
  };
  std::uint64_t Sequence() const;
  void Publish(std::int64_t job_id, const v1::JobEvent& event);
  /// Events of `job_id` with seq > after, oldest first; waits up to `timeout` for the
  /// first one (returns empty on timeout).
  std::vector<Event> Wait(std::int64_t job_id, std::uint64_t after, std::chrono::milliseconds timeout) const;

 private:
  mutable std::mutex mu_;
  mutable std::condition_variable cv_;
  std::uint64_t seq_ = 0;
  std::map<std::int64_t, std::deque<Event>> events_;  ///< per job, the last kPerJob events
};

class JobRunner {
 public:
  static Result<std::unique_ptr<JobRunner>> Start(Archive* archive, JobOptions options);
  ~JobRunner();  ///< Stop()
  JobRunner(const JobRunner&) = delete;
  JobRunner& operator=(const JobRunner&) = delete;

  /// AlignSession: validates the request (session exists and is not the asset's root,
  /// method known, the method's data present, options valid, reference ids placed
  /// sessions of the same asset), then returns the session's queued/running job when its
  /// params are the same (FAILED_PRECONDITION when different), or creates a job: a job
  /// that ended (interrupted ones too) keeps its record, the new run gets a new id.
  /// RESOURCE_EXHAUSTED when the queue is full (nothing stored).
  Result<JobRecord> Submit(const v1::AlignSessionRequest& request);
  /// FAILED_PRECONDITION for a job in a final state; NOT_FOUND unknown id. For a running
  /// job waits up to `wait` for it to stop and returns its state then.
  Result<JobRecord> Cancel(std::int64_t job_id, std::chrono::milliseconds wait = std::chrono::milliseconds(3000));
  /// Stops the workers (see above). Idempotent.
  void Stop();

  const JobHub& hub() const { return hub_; }
  size_t queued() const;
  size_t running() const;

 private:
  JobRunner(Archive* archive, JobOptions options);
  void Work();
  void Run(std::int64_t job_id);
  Status Enqueue(std::int64_t job_id, bool force);
  void PublishRecord(const JobRecord& job, const std::string& message);
  Result<PipelineOptions> Resolve(const v1::AlignSessionRequest& params) const;

  Archive* archive_;
  JobOptions options_;
  JobHub hub_;
  std::mutex mu_submit_;  ///< serialises Submit (one decision per session at a time)
  mutable std::mutex mu_;
  std::condition_variable cv_;        ///< queue changes, stop
  std::condition_variable done_cv_;   ///< a running job ended
  std::deque<std::int64_t> queue_;
  struct Running {
    std::shared_ptr<std::atomic<bool>> cancel;
    bool by_user = false;
  };
  std::map<std::int64_t, Running> running_;
  bool stopping_ = false;
  std::vector<std::thread> workers_;
};

}  // namespace vlma::server
