// Session: metadata, the alignment report (stages, matches, relative poses, spline span,
// uncertainty where the server reports it), downloads, and its jobs with live progress.
import {
  allows, caller, decodeBase64, describeError, fillPath, get, getAll, hasRpc, notAllowedText, post, query, routeOf, stream,
} from './api.js';
import { followJob } from './jobs.js';
import { MapView } from './map.js';
import {
  add, definitionList, download, errorBox, fmtBytes, fmtDateTime, fmtDuration, fmtNumber, h, isPlaced, jobBadge,
  jobFinished, nsToS, plural, progressBar, stateBadge, table,
} from './ui.js';

export const name = 'session';

const METHODS = [['vlma', 'vlma (visual + lidar, non-rigid)'], ['vlma-rigid', 'vlma-rigid'], ['vma', 'vma (visual only)'], ['lma', 'lma (lidar only)'], ['gicp', 'gicp (whole-map)']];

export async function render(main, where, context) {
  const id = where.parts[1];
  const { signal } = context;
  const s = await get(`/v1/sessions/${encodeURIComponent(id)}`, { signal });
  document.title = `${s.name} · ${s.asset} · vlma`;
  const hasAlignment = ['SESSION_STATE_ROOT', 'SESSION_STATE_ALIGNED', 'SESSION_STATE_NO_OVERLAP'].includes(s.state);
  const [alignment, jobs, who] = await Promise.all([
    hasAlignment ? get(`/v1/sessions/${s.sessionId}/alignment`, { signal }) : null,
    getAll(`/v1/jobs${query({ sessionId: s.sessionId })}`, 'jobs', { signal }),
    caller().catch(() => null),
  ]);
  const ctx = { ...context, who };
  const duration = nsToS(Number(s.endNs) - Number(s.startNs));
  const metadata = Object.entries(s.metadata || {}).sort();
  add(main,
    h('nav', { class: 'crumbs', 'aria-label': 'Breadcrumb' }, h('a', { href: '#/' }, 'Assets'), ' / ',
      h('a', { href: `#/assets/${encodeURIComponent(s.asset)}`, id: 'asset-link' }, s.asset), ' / ', s.name),
    h('div', { class: 'title-row' }, h('h1', null, s.name), stateBadge(s.state)),
    s.message ? h('p', { class: `state-message ${['SESSION_STATE_FAILED', 'SESSION_STATE_NO_OVERLAP'].includes(s.state) ? 'warn' : ''}`, id: 'state-message' }, s.message) : null,
    h('div', { class: 'columns' },
      h('section', { class: 'panel', 'aria-labelledby': 'meta-title', id: 'session-meta' },
        h('h2', { id: 'meta-title' }, 'Session'),
        definitionList([
          ['Session id', String(s.sessionId), 'id'],
          ['Captured', fmtDateTime(s.captureTime), 'capture'],
          ['Archived', fmtDateTime(s.createTime), 'created'],
          ['Duration', fmtDuration(duration), 'duration'],
          ['Poses', fmtNumber(s.poseCount), 'poses'],
          ['Images', s.imageCount ? fmtNumber(s.imageCount) : 'none (lidar only)', 'images'],
          ['Scans', fmtNumber(s.scanCount), 'scans'],
          ['Archived size', fmtBytes(s.sizeBytes), 'size'],
          ...metadata.map(([k, v]) => [k, v]),
        ])),
      h('section', { class: 'panel', 'aria-labelledby': 'actions-title' },
        h('h2', { id: 'actions-title' }, 'Align and download'),
        alignForm(s, main, ctx),
        downloads(s))),
    isPlaced(s.state) ? sessionMap(s, alignment, signal) : null,
    jobsPanel(jobs, where.query.get('job'), ctx),
    alignment ? report(s, alignment) : h('section', { class: 'panel' }, h('h2', null, 'Alignment'),
      h('p', { class: 'muted', id: 'no-alignment' }, s.state === 'SESSION_STATE_FAILED'
        ? 'The last alignment failed (see the message above and the job below). Align it again when the cause is fixed.'
        : 'Not aligned yet. Align it against every placed session of the asset with the button above.')));
}

function alignForm(s, main, ctx) {
  const method = h('select', { id: 'align-method', 'aria-label': 'Method' }, METHODS.map(([v, label]) => h('option', { value: v }, label)));
  const status = h('div', { id: 'align-status', 'aria-live': 'polite' });
  const button = h('button', { type: 'button', id: 'align' }, s.state === 'SESSION_STATE_PENDING' ? 'Align against the archive' : 'Align again');
  if (s.state === 'SESSION_STATE_ROOT') {
    return h('p', { class: 'muted' }, 'This is the root session: it defines the asset frame, so it is not aligned.');
  }
  if (!allows(ctx.who, 'uploader')) return h('p', { class: 'muted', id: 'align-not-allowed' }, notAllowedText(ctx.who, 'align sessions', 'uploader'));
  button.addEventListener('click', async () => {
    button.disabled = true;
    status.replaceChildren(h('span', { class: 'small' }, 'Queueing…'));
    try {
      const job = await post(`/v1/sessions/${s.sessionId}:align`, { method: method.value });
      ctx.navigate(`#/sessions/${s.sessionId}${query({ job: job.jobId })}`, { replace: true });
    } catch (e) {
      status.replaceChildren(errorBox(describeError(e)));
      button.disabled = false;
    }
  });
  return h('div', { class: 'align-form' }, h('div', { class: 'row' }, method, button), status);
}

// ---- where the session lies: its trajectory and points with those of its references

function sessionMap(s, alignment, signal) {
  const refs = [...new Set((alignment && alignment.relative || []).map((r) => String(r.referenceSessionId)))];
  const ids = [String(s.sessionId), ...refs];
  const colors = [[255, 159, 67], [72, 180, 255], [128, 237, 153], [239, 71, 111], [190, 120, 255]];
  const map = new MapView({ asset: s.asset, id: 'session-map', label: `Map of ${s.name} (orange) and the sessions it was aligned against` });
  signal.addEventListener('abort', () => map.destroy());
  map.setColorMode('session');
  const legend = h('p', { class: 'small muted' }, `${s.name} in orange`, refs.length ? `; the sessions it was aligned against in ${refs.length === 1 ? 'blue' : 'other colours'}.` : '.');
  (async () => {
    await map.load();
    const sessions = await Promise.all(ids.map(async (id, i) => {
      const t = await get(`/v1/sessions/${id}/trajectory${query({ frame: 'asset' })}`, { signal });
      return { id, name: id, color: colors[i % colors.length], visible: true, xyz: new Float64Array((t.samples || []).flatMap((x) => [x.pose.x || 0, x.pose.y || 0, x.pose.z || 0])) };
    }));
    map.setSessions(sessions);
    map.fit();
  })().catch((e) => { if (e.name !== 'AbortError') legend.replaceWith(errorBox(`The map could not be loaded: ${describeError(e)}`)); });
  return h('section', { class: 'panel', 'aria-labelledby': 'session-map-title' }, h('h2', { id: 'session-map-title' }, 'In the asset frame'), legend, map.element);
}

// ---- downloads

function downloads(s) {
  const placed = isPlaced(s.state);
  const status = h('div', { id: 'download-status', 'aria-live': 'polite', class: 'small' });
  const note = placed ? null : h('p', { class: 'muted small' }, 'Asset-frame downloads need the session to be aligned first.');
  const trajectory = (frame, label) => h('button', {
    type: 'button', class: 'secondary', disabled: frame === 'asset' && !placed, id: `download-${frame}`,
    onclick: async () => {
      try {
        const t = await get(`/v1/sessions/${s.sessionId}/trajectory${query({ frame })}`);
        download(`${s.name}.${frame}.tum`, new Blob([t.text], { type: 'text/plain' }));
        status.textContent = `Downloaded ${plural((t.samples || []).length, 'pose')} (${t.frame} frame).`;
      } catch (e) { status.replaceChildren(errorBox(describeError(e))); }
    },
  }, label);
  const map = h('button', {
    type: 'button', class: 'secondary', disabled: !placed, id: 'download-map',
    onclick: async () => {
      const parts = [];
      let received = 0;
      try {
        status.textContent = 'Building the map on the server…';
        await stream(`/v1/sessions/${s.sessionId}/map${query({ frame: 'asset' })}`, (chunk) => {
          const bytes = decodeBase64(chunk.data);
          parts.push(bytes);
          received += bytes.length;
          status.textContent = `Receiving the map: ${fmtBytes(received)}${chunk.totalBytes ? ` of ${fmtBytes(chunk.totalBytes)}` : ''}`;
        });
        download(`${s.name}.asset.ply`, new Blob(parts, { type: 'application/octet-stream' }));
        status.textContent = `Downloaded the map (${fmtBytes(received)}, PLY, asset frame).`;
      } catch (e) { status.replaceChildren(errorBox(describeError(e))); }
    },
  }, 'Map (PLY, asset frame)');
  const changeMap = h('span', { id: 'download-changes' });
  hasRpc('ExportChangeMap').then(async (has) => {
    if (!has) {
      changeMap.replaceChildren(h('span', { class: 'muted small' }, 'Change map: not available on this server.'));
      return;
    }
    const route = await routeOf('ExportChangeMap');
    changeMap.replaceChildren(h('button', {
      type: 'button', class: 'secondary', disabled: !placed,
      onclick: async () => {
        const parts = [];
        try {
          await stream(fillPath(route.path, { session_id: s.sessionId, sessionId: s.sessionId }), (chunk) => parts.push(decodeBase64(chunk.data)));
          download(`${s.name}.changes.ply`, new Blob(parts));
        } catch (e) { status.replaceChildren(errorBox(describeError(e))); }
      },
    }, 'Change map (PLY)'));
  }, () => {});
  return h('div', { class: 'downloads' }, h('h3', null, 'Downloads'),
    h('div', { class: 'row wrap' }, trajectory('asset', 'Trajectory (asset frame, TUM)'), trajectory('session', 'Trajectory (own frame, TUM)'), map, changeMap),
    note, status);
}

// ---- jobs of the session, the live one followed

function jobRow(job, onCancel) {
  const cancellable = onCancel && (job.state === 'JOB_STATE_QUEUED' || job.state === 'JOB_STATE_RUNNING');
  return h('tr', { dataset: { job: job.jobId, state: job.state } },
    h('td', null, h('a', { href: `#/jobs${query({ job: job.jobId })}` }, `#${job.jobId}`)),
    h('td', null, job.method || 'vlma'),
    h('td', null, jobBadge(job.state)),
    h('td', { class: 'progress-cell' }, progressBar(job.percent, `job ${job.jobId} progress`), h('span', { class: 'small' }, `${fmtNumber(job.percent, 0)} % ${job.stage || ''}`)),
    h('td', { class: 'small' }, fmtDateTime(job.createTime)),
    h('td', { class: 'small msg' }, job.message || ''),
    h('td', null, cancellable ? h('button', { type: 'button', class: 'secondary small', onclick: () => onCancel(job) }, 'Cancel') : null));
}

function jobsPanel(jobs, focusJob, ctx) {
  const body = h('tbody');
  const status = h('div', { 'aria-live': 'polite' });
  const byId = new Map(jobs.map((j) => [String(j.jobId), j]));
  const redraw = () => {
    body.replaceChildren(...[...byId.values()].sort((a, b) => Number(b.jobId) - Number(a.jobId)).map((j) => jobRow(j, allows(ctx.who, 'uploader') ? cancel : null)));
  };
  async function cancel(job) {
    try {
      byId.set(String(job.jobId), await post(`/v1/jobs/${job.jobId}:cancel`, {}));
      redraw();
    } catch (e) { status.replaceChildren(errorBox(describeError(e))); }
  }
  redraw();
  const live = [...byId.values()].find((j) => String(j.jobId) === String(focusJob) && !jobFinished(j.state)) ||
    [...byId.values()].find((j) => !jobFinished(j.state));
  if (live) {
    followJob(live.jobId, (job) => { byId.set(String(job.jobId), job); redraw(); }, { signal: ctx.signal }).then((job) => {
      if (ctx.signal.aborted) return;
      status.replaceChildren(h('p', { id: 'job-finished', dataset: { state: job.state } }, `Job #${job.jobId} ${jobBadge(job.state).textContent}. `,
        h('button', { type: 'button', class: 'secondary small', onclick: () => ctx.navigate(location.hash, { replace: true }) }, 'Show the result')));
      if (job.state === 'JOB_STATE_SUCCEEDED') ctx.navigate(location.hash.replace(/\?.*$/, ''), { replace: true });
    }, (e) => { if (e.name !== 'AbortError') status.replaceChildren(errorBox(describeError(e))); });
  }
  return h('section', { class: 'panel', 'aria-labelledby': 'jobs-title', id: 'session-jobs' },
    h('h2', { id: 'jobs-title' }, 'Alignment jobs'),
    jobs.length ? h('div', { class: 'table-wrap' }, h('table', null,
      h('thead', null, h('tr', null, ['Job', 'Method', 'State', 'Progress', 'Created', 'Message', ''].map((t) => h('th', { scope: 'col' }, t)))), body))
      : h('p', { class: 'muted' }, 'No alignment job has run for this session.'),
    status);
}

// ---- the alignment report

function report(s, a) {
  const q = a.quality || {};
  const sp = a.spline || {};
  const begin = Number(sp.validBeginNs || 0), end = Number(sp.validEndNs || 0);
  const start = Number(s.startNs), stop = Number(s.endNs);
  const cover = stop > start && end > begin ? Math.max(0, Math.min(end, stop) - Math.max(begin, start)) / (stop - start) : 0;
  const spanText = end > begin
    ? `${fmtDuration(nsToS(begin - start))} to ${fmtDuration(nsToS(end - start))} into the session (${fmtNumber(100 * cover, 0)} % of it); outside, the transform is held at its end value`
    : (a.state === 'SESSION_STATE_ROOT' ? 'the whole session (identity)' : '—');
  const sections = [
    h('h2', { id: 'report-title' }, 'Alignment report'),
    definitionList([
      ['Result', stateBadge(a.state), 'state'],
      a.message ? ['Message', a.message] : null,
      a.method ? ['Method', a.method, 'method'] : null,
      Number(a.jobId) ? ['Job', h('a', { href: `#/jobs${query({ job: a.jobId })}` }, `#${a.jobId}`)] : null,
      ['Candidates', fmtNumber(q.candidates), 'candidates'],
      ['Accepted matches', fmtNumber(q.acceptedMatches), 'accepted'],
      ['Relative poses', fmtNumber(q.relativePoses), 'relative-poses'],
      ['Fit residual', `${fmtNumber(Number(q.translationResidualRmsM || 0) * 100, 1)} cm, ${fmtNumber(q.rotationResidualRmsDeg, 2)}° rms`],
      ['Spline', `${plural(q.controlPoses || 0, 'control pose')}${q.knotSpacingS ? `, knots every ${fmtNumber(q.knotSpacingS, 1)} s` : ''}, ${q.splineConverged ? 'converged' : 'not converged'}`],
      ['Valid span', spanText, 'span'],
      ['Pipeline time', fmtDuration(Number(q.totalMs || 0) / 1000)],
    ]),
    stagesTable(a.stages || []),
    relativeTable(s, a.relative || []),
    uncertainty(a),
    matchesTable(a.matches || [], Number(s.startNs)),
  ];
  return h('section', { class: 'panel report', 'aria-labelledby': 'report-title', id: 'alignment-report' }, sections);
}

function stagesTable(stages) {
  if (!stages.length) return null;
  const maxMs = Math.max(1, ...stages.map((x) => Number(x.timeMs || 0)));
  return h('div', null, h('h3', null, 'Stages'), table(['Stage', 'In', 'Out', 'Time', ''], stages.map((st) =>
    h('tr', { dataset: { stage: st.name } },
      h('td', null, st.name), h('td', { class: 'num' }, fmtNumber(Number(st.in))), h('td', { class: 'num' }, fmtNumber(Number(st.out))),
      h('td', { class: 'num' }, fmtDuration(Number(st.timeMs || 0) / 1000)),
      h('td', { class: 'bar-cell' }, h('span', { class: 'hbar', style: { width: `${(100 * Number(st.timeMs || 0)) / maxMs}%` } })))), { id: 'stages' }));
}

function relativeTable(s, relative) {
  if (!relative.length) return null;
  return h('div', null, h('h3', null, 'Relative poses to the references'), table(['Reference session', 'Samples', 'Span', ''], relative.map((r) => {
    const t = (r.samples || []).map((x) => Number(x.stampNs));
    const span = t.length ? `${fmtDuration(nsToS(Math.min(...t) - Number(s.startNs)))} – ${fmtDuration(nsToS(Math.max(...t) - Number(s.startNs)))}` : '—';
    return h('tr', { dataset: { reference: r.referenceSessionId } },
      h('td', null, h('a', { href: `#/sessions/${r.referenceSessionId}` }, `session ${r.referenceSessionId}`)),
      h('td', { class: 'num' }, fmtNumber(t.length)), h('td', null, span),
      h('td', null, h('a', { href: `#/compare${query({ a: r.referenceSessionId, b: s.sessionId })}` }, 'compare')));
  }), { id: 'relative' }));
}

/// Any uncertainty figures the server reports (covariances, sigmas), shown as found.
function uncertainty(a) {
  const found = [];
  const walk = (o, path) => {
    if (!o || typeof o !== 'object' || found.length > 20) return;
    for (const [k, v] of Object.entries(o)) {
      if (/sigma|covariance|uncertainty|stddev/i.test(k) && (typeof v === 'number' || typeof v === 'string')) found.push([path + k, v]);
      else if (/sigma|covariance|uncertainty/i.test(k) && Array.isArray(v) && v.length && typeof v[0] !== 'object') found.push([path + k, v.slice(0, 6).join(', ') + (v.length > 6 ? ', …' : '')]);
      else if (!Array.isArray(v) && typeof v === 'object') walk(v, path + k + '.');
    }
  };
  walk(a, '');
  const sample = (a.samples || []).find((x) => Object.keys(x).some((k) => /sigma|covariance/i.test(k)));
  if (sample) walk(sample, 'samples[0].');
  return h('div', { id: 'uncertainty' }, h('h3', null, 'Uncertainty'),
    found.length ? definitionList(found.map(([k, v]) => [k, typeof v === 'number' ? fmtNumber(v, 4) : String(v)]))
      : h('p', { class: 'muted small' }, 'This server does not report an uncertainty for the placement.'));
}

function matchesTable(matches, startNs) {
  if (!matches.length) return h('p', { class: 'muted' }, 'No candidate matches.');
  const verdicts = {};
  for (const m of matches) verdicts[m.verdict || '?'] = (verdicts[m.verdict || '?'] || 0) + 1;
  const limit = 60;
  const body = h('tbody');
  const filter = h('select', { id: 'match-filter', 'aria-label': 'Show matches' }, h('option', { value: '' }, 'all matches'),
    Object.keys(verdicts).sort().map((v) => h('option', { value: v }, `only ${v}`)));
  let shown = matches;
  const fill = (n) => body.replaceChildren(...shown.slice(0, n).map((m) => h('tr', { class: m.verdict === 'accepted' ? 'accepted' : '' },
    h('td', { class: 'num' }, fmtNumber(nsToS(Number(m.targetTimeNs) - startNs), 2)),
    h('td', null, h('a', { href: `#/sessions/${m.referenceSessionId}` }, String(m.referenceSessionId))),
    h('td', { class: 'num' }, fmtNumber(m.bowScore, 3)),
    h('td', null, m.lidarRetrieved ? 'lidar' : 'visual'),
    h('td', { class: 'num' }, m.verified ? fmtNumber(m.inliers) : '—'),
    h('td', { class: 'num' }, fmtNumber(m.scDistance, 3)),
    h('td', { class: 'num' }, m.registered ? `${fmtNumber(Number(m.fitnessMeanM || 0) * 100, 1)} cm` : '—'),
    h('td', null, m.verdict))));
  const more = h('button', { type: 'button', class: 'secondary small', onclick: () => { fill(shown.length); more.hidden = true; } });
  const refill = () => {
    shown = filter.value ? matches.filter((m) => m.verdict === filter.value) : matches;
    fill(limit);
    more.textContent = `Show all ${shown.length}`;
    more.hidden = shown.length <= limit;
  };
  filter.addEventListener('change', refill);
  refill();
  return h('div', null, h('h3', null, 'Matches'),
    h('div', { class: 'row' }, h('p', { class: 'chips', id: 'verdicts' }, Object.entries(verdicts).sort((x, y) => y[1] - x[1]).map(([v, n]) => h('span', { class: `badge verdict-${v}`, dataset: { verdict: v, count: n } }, `${n} ${v}`))), filter),
    h('p', { class: 'muted small' }, 'Every candidate place match and the first stage that rejected it ("accepted": used for the alignment; "thinned": a redundant match of the same place).'),
    h('div', { class: 'table-wrap' }, h('table', { id: 'matches' },
      h('thead', null, h('tr', null, ['Time in session (s)', 'Reference', 'BoW score', 'Proposed by', 'Inliers', 'SC distance', 'GICP fitness', 'Verdict'].map((t) => h('th', { scope: 'col' }, t)))),
      body)), more);
}
