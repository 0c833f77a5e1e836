// Jobs: queued, running and finished alignment jobs; the running one followed live over
// the watch stream, the list refreshed while any job is active; cancel.
import { allows, caller, describeError, get, notAllowedText, post, query } from './api.js';
import { followJob } from './jobs.js';
import { errorBox, fmtDateTime, fmtDuration, fmtNumber, h, jobBadge, jobFinished, mapLimit, progressBar } from './ui.js';

export const name = 'jobs';

const PAGE = 100;

function elapsed(job) {
  const start = Date.parse(job.startTime || '');
  if (!isFinite(start)) return '—';
  const end = Date.parse(job.endTime || '') || Date.now();
  return fmtDuration((end - start) / 1000);
}

export async function render(main, where, { signal }) {
  document.title = 'Jobs · vlma';
  const focus = where.query.get('job');
  const status = h('div', { 'aria-live': 'polite', id: 'jobs-status' });
  const body = h('tbody');
  const filter = h('select', { id: 'jobs-filter', 'aria-label': 'Show jobs' },
    h('option', { value: '' }, 'all jobs'), h('option', { value: 'active' }, 'queued and running'), h('option', { value: 'done' }, 'finished'));
  main.append(h('div', { class: 'title-row' }, h('h1', null, 'Alignment jobs'), h('label', { class: 'small' }, 'Show ', filter)), status,
    h('div', { class: 'table-wrap' }, h('table', { id: 'jobs-table' },
      h('thead', null, h('tr', null, ['Job', 'Session', 'Method', 'State', 'Progress', 'Created', 'Ran for', 'Message', ''].map((t) => h('th', { scope: 'col' }, t)))),
      body)));

  const who = await caller().catch(() => null);
  const mayCancel = allows(who, 'uploader');
  if (!mayCancel) status.replaceChildren(h('p', { class: 'muted', id: 'cancel-not-allowed' }, notAllowedText(who, 'cancel jobs', 'uploader')));
  let jobs = new Map();
  let following = null;  // job id followed over the stream
  const names = new Map();  // session id -> Session (its name and asset), fetched once
  const sessionCell = (id) => {
    const s = names.get(String(id));
    return s ? [h('a', { href: `#/sessions/${id}` }, s.name), h('div', { class: 'muted small' }, s.asset)]
      : h('a', { href: `#/sessions/${id}` }, `session ${id}`);
  };
  const fetchNames = async () => {
    const missing = [...new Set([...jobs.values()].map((j) => String(j.sessionId)))].filter((id) => !names.has(id));
    if (!missing.length) return;
    await mapLimit(missing, 2, async (id) => {
      try { names.set(id, await get(`/v1/sessions/${id}`, { signal })); } catch (e) { names.set(id, null); }
    });
    draw();
  };
  const draw = () => {
    const rows = [...jobs.values()].sort((a, b) => Number(b.jobId) - Number(a.jobId)).filter((j) =>
      filter.value === '' || (filter.value === 'active') === !jobFinished(j.state));
    body.replaceChildren(...rows.map((j) => {
      const active = !jobFinished(j.state);
      return h('tr', { dataset: { job: j.jobId, state: j.state }, class: String(j.jobId) === focus ? 'focus' : '' },
        h('td', null, `#${j.jobId}`),
        h('td', null, sessionCell(j.sessionId)),
        h('td', null, j.method || 'vlma'),
        h('td', null, jobBadge(j.state)),
        h('td', { class: 'progress-cell' }, progressBar(j.percent, `job ${j.jobId} progress`),
          h('span', { class: 'small', dataset: { field: 'progress' } }, `${fmtNumber(j.percent, 0)} %${j.stage ? ` · ${j.stage}` : ''}`)),
        h('td', { class: 'small' }, fmtDateTime(j.createTime)),
        h('td', { class: 'small' }, elapsed(j)),
        h('td', { class: 'small msg' }, j.message || ''),
        h('td', null, active && mayCancel ? h('button', { type: 'button', class: 'secondary small', dataset: { cancel: j.jobId }, onclick: () => cancel(j) }, 'Cancel') : null));
    }));
    if (!rows.length) body.append(h('tr', null, h('td', { colspan: 9, class: 'muted', id: 'no-jobs' }, jobs.size ? 'No job in this state.' : 'No alignment job has run yet. Start one from a session\'s page.')));
  };
  filter.addEventListener('change', draw);

  async function cancel(job) {
    try {
      const j = await post(`/v1/jobs/${job.jobId}:cancel`, {});
      jobs.set(String(j.jobId), j);
      draw();
    } catch (e) { status.replaceChildren(errorBox(describeError(e))); }
  }

  async function refresh() {
    const reply = await get(`/v1/jobs${query({ pageSize: PAGE })}`, { signal });
    const next = new Map((reply.jobs || []).map((j) => [String(j.jobId), j]));
    if (following && jobs.has(following)) next.set(following, jobs.get(following));  // the stream is fresher
    jobs = next;
    draw();
    fetchNames();
    const live = [...jobs.values()].find((j) => String(j.jobId) === focus && !jobFinished(j.state)) ||
      [...jobs.values()].filter((j) => j.state === 'JOB_STATE_RUNNING').pop();
    if (live && !following) follow(String(live.jobId));
  }

  function follow(id) {
    following = id;
    followJob(id, (job) => { jobs.set(String(job.jobId), job); draw(); }, { signal }).then((job) => {
      following = null;
      status.replaceChildren(h('p', { class: 'small', id: 'followed-done', dataset: { job: job.jobId, state: job.state } },
        `Job #${job.jobId} ${jobBadge(job.state).textContent}${job.message ? `: ${job.message}` : ''}.`));
    }, (e) => {
      following = null;
      if (e.name !== 'AbortError') status.replaceChildren(errorBox(describeError(e)));
    });
  }

  await refresh();
  // While anything is queued or running, refresh the list (the stream covers one job).
  const timer = setInterval(() => {
    if ([...jobs.values()].some((j) => !jobFinished(j.state))) refresh().catch((e) => { if (e.name !== 'AbortError') status.replaceChildren(errorBox(describeError(e))); });
  }, 2000);
  signal.addEventListener('abort', () => clearInterval(timer));
}
