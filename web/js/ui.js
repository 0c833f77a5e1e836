// Small DOM and formatting helpers shared by the views.

/// h('a', {href: '#/', class: 'x'}, 'text', child...) -> element. Attributes starting with
/// "on" become listeners; `dataset` and `style` objects are merged; null children skipped.
export function h(tag, attrs, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
    else if (k === 'dataset') Object.assign(el.dataset, v);
    else if (k === 'style' && typeof v === 'object') Object.assign(el.style, v);
    else if (k === 'class') el.className = v;
    else if (v === true) el.setAttribute(k, '');
    else el.setAttribute(k, String(v));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    if (Array.isArray(c)) append(el, c);
    else el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

/// el.append(...children) that skips null / undefined / false (optional parts of a view).
export function add(el, ...children) {
  append(el, children);
  return el;
}

export function clear(el) {
  while (el.firstChild) el.removeChild(el.firstChild);
  return el;
}

// ---- states

export const SESSION_STATES = {
  SESSION_STATE_PENDING: { name: 'pending', label: 'Pending', glyph: '○' },
  SESSION_STATE_ROOT: { name: 'root', label: 'Root', glyph: '★' },
  SESSION_STATE_ALIGNED: { name: 'aligned', label: 'Aligned', glyph: '●' },
  SESSION_STATE_NO_OVERLAP: { name: 'no_overlap', label: 'No overlap', glyph: '◌' },
  SESSION_STATE_FAILED: { name: 'failed', label: 'Failed', glyph: '✕' },
  SESSION_STATE_UNSPECIFIED: { name: 'unknown', label: 'Unknown', glyph: '?' },
};

export function sessionState(s) {
  return SESSION_STATES[s] || SESSION_STATES.SESSION_STATE_UNSPECIFIED;
}

export function isPlaced(state) {
  return state === 'SESSION_STATE_ROOT' || state === 'SESSION_STATE_ALIGNED';
}

export function stateBadge(state) {
  const s = sessionState(state);
  return h('span', { class: `badge state-${s.name}`, dataset: { state: s.name } }, h('span', { 'aria-hidden': 'true' }, s.glyph), ' ', s.label);
}

const JOB_STATES = {
  JOB_STATE_QUEUED: 'queued', JOB_STATE_RUNNING: 'running', JOB_STATE_SUCCEEDED: 'succeeded',
  JOB_STATE_FAILED: 'failed', JOB_STATE_CANCELLED: 'cancelled', JOB_STATE_INTERRUPTED: 'interrupted',
};

export function jobState(state) {
  return JOB_STATES[state] || 'unknown';
}

export function jobFinished(state) {
  return ['JOB_STATE_SUCCEEDED', 'JOB_STATE_FAILED', 'JOB_STATE_CANCELLED', 'JOB_STATE_INTERRUPTED'].includes(state);
}

export function jobBadge(state) {
  const name = jobState(state);
  return h('span', { class: `badge job-${name}`, dataset: { jobState: name } }, name);
}

// ---- numbers and times (UTC everywhere, as the API)

export function fmtDate(ts) {
  if (!ts) return '—';
  const d = new Date(ts);
  return isNaN(d) ? '—' : d.toISOString().slice(0, 10);
}

export function fmtDateTime(ts) {
  if (!ts) return '—';
  const d = new Date(ts);
  return isNaN(d) ? '—' : d.toISOString().slice(0, 16).replace('T', ' ') + ' UTC';
}

export function fmtNumber(v, digits = 0) {
  if (v === undefined || v === null || !isFinite(v)) return '—';
  return Number(v).toLocaleString('en-US', { minimumFractionDigits: digits, maximumFractionDigits: digits });
}

export function fmtBytes(n) {
  n = Number(n || 0);
  const units = ['B', 'KB', 'MB', 'GB', 'TB'];
  let u = 0;
  while (n >= 1000 && u < units.length - 1) { n /= 1000; u++; }
  return `${n.toFixed(n >= 100 || u === 0 ? 0 : 1)} ${units[u]}`;
}

export function fmtDuration(seconds) {
  if (!isFinite(seconds)) return '—';
  if (seconds < 1) return `${Math.round(seconds * 1000)} ms`;
  if (seconds < 90) return `${seconds.toFixed(1)} s`;
  const m = Math.floor(seconds / 60), s = Math.round(seconds % 60);
  if (m < 90) return `${m} min ${s} s`;
  return `${Math.floor(m / 60)} h ${m % 60} min`;
}

/// int64 nanoseconds (JSON string) -> seconds as a double.
export function nsToS(ns) {
  return Number(ns || 0) / 1e9;
}

export function plural(n, one, many) {
  return `${fmtNumber(n)} ${n === 1 ? one : (many || one + 's')}`;
}

// ---- colours

/// Capture-date ramp: bright on the dark map, distinct from the height colours.
const DATE_STOPS = [[76, 201, 240], [128, 237, 153], [255, 209, 102], [247, 127, 0], [239, 71, 111], [190, 120, 255]];

export function rampColor(t, stops = DATE_STOPS) {
  t = Math.min(1, Math.max(0, isFinite(t) ? t : 0));
  const x = t * (stops.length - 1);
  const i = Math.min(stops.length - 2, Math.floor(x));
  const f = x - i;
  return stops[i].map((c, k) => Math.round(c + (stops[i + 1][k] - c) * f));
}

export function cssColor(rgb) {
  return `rgb(${rgb[0]}, ${rgb[1]}, ${rgb[2]})`;
}

/// Session colours by capture time: oldest -> newest along the ramp.
export function sessionColors(sessions) {
  const times = sessions.map((s) => Date.parse(s.captureTime) || 0);
  const lo = Math.min(...times), hi = Math.max(...times);
  const out = new Map();
  sessions.forEach((s, i) => {
    const t = hi > lo ? (times[i] - lo) / (hi - lo) : (sessions.length > 1 ? i / (sessions.length - 1) : 0);
    out.set(String(s.sessionId), rampColor(t));
  });
  return out;
}

/// Height ramp for map points: muted blue-grey to sand, so trajectories stand out.
export const HEIGHT_STOPS = [[62, 84, 120], [70, 128, 150], [112, 162, 138], [186, 182, 128], [232, 214, 176]];

// ---- small widgets

export function progressBar(percent, label) {
  const p = Math.max(0, Math.min(100, Number(percent) || 0));
  return h('div', { class: 'progress', role: 'progressbar', 'aria-valuemin': 0, 'aria-valuemax': 100, 'aria-valuenow': Math.round(p), 'aria-label': label || 'progress' },
    h('div', { class: 'bar', style: { width: `${p}%` } }));
}

export function errorBox(message) {
  return h('div', { class: 'error', role: 'alert' }, message);
}

export function definitionList(rows) {
  return h('dl', { class: 'facts' }, rows.filter(Boolean).map(([k, v, key]) => [h('dt', null, k), h('dd', key ? { dataset: { field: key } } : null, v)]));
}

/// A table inside a horizontally scrolling wrapper (phones).
export function table(headers, rows, attrs = {}) {
  return h('div', { class: 'table-wrap' },
    h('table', attrs,
      h('thead', null, h('tr', null, headers.map((t) => h('th', { scope: 'col' }, t)))),
      h('tbody', null, rows)));
}

export function download(filename, blob) {
  const url = URL.createObjectURL(blob);
  const a = h('a', { href: url, download: filename, hidden: true });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

/// Runs async tasks with at most `limit` at a time (keeps page requests polite).
export async function mapLimit(items, limit, fn) {
  const out = new Array(items.length);
  let next = 0;
  const worker = async () => {
    while (next < items.length) {
      const i = next++;
      out[i] = await fn(items[i], i);
    }
  };
  await Promise.all(Array.from({ length: Math.min(limit, items.length) }, worker));
  return out;
}
