// Following an alignment job live: the WatchJob stream (NDJSON over REST), falling back to
// polling GetJob when the server refuses another stream.
import { ApiError, get, stream } from './api.js';
import { jobFinished } from './ui.js';

/// Calls onJob(job, event) for every change until the job reaches a final state; resolves
/// to the final job. Aborts with `signal`.
export async function followJob(jobId, onJob, { signal } = {}) {
  let last = null;
  try {
    await stream(`/v1/jobs/${encodeURIComponent(jobId)}:watch`, (event) => {
      last = event.job;
      onJob(event.job, event);
    }, { signal });
    if (last && jobFinished(last.state)) return last;
  } catch (e) {
    if (e.name === 'AbortError') throw e;
    // 429 (stream budget), 501/404 (no streaming on this server), a dropped stream: poll.
    if (!(e instanceof ApiError) || e.needsSignIn || e.forbidden) throw e;
  }
  for (;;) {
    const job = await get(`/v1/jobs/${encodeURIComponent(jobId)}`, { signal });
    if (!last || job.state !== last.state || job.percent !== last.percent || job.stage !== last.stage) onJob(job, null);
    last = job;
    if (jobFinished(job.state)) return job;
    await new Promise((resolve, reject) => {
      const t = setTimeout(resolve, 1000);
      if (signal) signal.addEventListener('abort', () => { clearTimeout(t); reject(new DOMException('aborted', 'AbortError')); }, { once: true });
    });
  }
}
