// "Who saw this place?": the observations of a point (FindObservations) with each session's
// thumbnail and capture date; the changes near it and its timeline where the server has
// change detection (feature-detected with GetServerInfo, not probed).
import { describeError, fillPath, get, hasRpc, query, routeOf } from './api.js';
import { cssColor, errorBox, fmtDate, fmtNumber, h } from './ui.js';

const thumbnails = new Map();

/// data: URL of the thumbnail nearest `stampNs` in the session, cached per page.
export function thumbnail(sessionId, stampNs) {
  const key = `${sessionId}@${stampNs}`;
  if (!thumbnails.has(key)) {
    thumbnails.set(key, get(`/v1/sessions/${encodeURIComponent(sessionId)}/thumbnail${query({ stampNs })}`).then(
      (t) => ({ url: `data:${t.contentType || 'image/jpeg'};base64,${t.data}`, stampNs: t.stampNs }),
      (e) => { thumbnails.delete(key); throw e; }));
  }
  return thumbnails.get(key);
}

/// An <img> (or a note) for a session's view at a stamp; sessions without images get a note.
export function thumbnailFigure(session, stampNs, caption) {
  const fig = h('figure', { class: 'thumb' });
  if (!session || !session.imageCount) {
    fig.append(h('div', { class: 'thumb-none' }, 'No images in this session (lidar only)'));
  } else {
    const img = h('img', { alt: `Camera view of ${session.name} near the place`, width: 160, height: 120, class: 'loading' });
    fig.append(img);
    thumbnail(session.sessionId, stampNs).then((t) => {
      img.src = t.url;
      img.classList.remove('loading');
      const dt = Math.abs(Number(t.stampNs) - Number(stampNs)) / 1e9;
      if (dt > 0.05) img.title = `nearest stored image, ${dt.toFixed(1)} s from the observation`;
    }, (e) => fig.replaceChildren(h('div', { class: 'thumb-none' }, describeError(e))));
  }
  if (caption) fig.append(h('figcaption', null, caption));
  return fig;
}

export async function renderPlace(panel, { asset, place, sessions, colors, onRadius, signal }) {
  const p = place;
  panel.replaceChildren(
    h('div', { class: 'panel-head' },
      h('h2', { id: 'place-title' }, 'Who saw this place'),
      h('p', { class: 'muted small', id: 'place-coords', dataset: { x: p.x, y: p.y, z: p.z, radius: p.radius } },
        `x ${p.x.toFixed(2)} m, y ${p.y.toFixed(2)} m, z ${p.z.toFixed(2)} m (asset frame), within `,
        radiusSelect(p.radius, onRadius), '.')),
    h('p', { class: 'muted' }, 'Looking up observations…'));
  const byId = new Map(sessions.map((s) => [String(s.sessionId), s]));
  let observations;
  try {
    const reply = await get(`/v1/assets/${encodeURIComponent(asset)}/observations${query({ x: p.x, y: p.y, z: p.z, radiusM: p.radius })}`, { signal });
    observations = reply.observations || [];
  } catch (e) {
    if (e.name === 'AbortError') return;
    panel.lastChild.replaceWith(errorBox(describeError(e)));
    return;
  }
  const list = h('ol', { class: 'observations', id: 'observations' });
  const selected = new Set();
  const compareLink = h('a', { class: 'button disabled', id: 'compare-selected', 'aria-disabled': 'true' }, 'Compare the two selected');
  const updateCompare = () => {
    const [a, b] = [...selected];
    if (selected.size === 2) {
      compareLink.href = `#/compare${query({ a, b, x: p.x.toFixed(3), y: p.y.toFixed(3), z: p.z.toFixed(3) })}`;
      compareLink.classList.remove('disabled');
      compareLink.removeAttribute('aria-disabled');
    } else {
      compareLink.removeAttribute('href');
      compareLink.classList.add('disabled');
      compareLink.setAttribute('aria-disabled', 'true');
    }
  };
  for (const o of observations) {
    const s = byId.get(String(o.sessionId));
    const box = h('input', { type: 'checkbox', id: `cmp-${o.sessionId}`, dataset: { session: o.sessionId } });
    box.addEventListener('change', () => {
      if (box.checked) selected.add(String(o.sessionId)); else selected.delete(String(o.sessionId));
      while (selected.size > 2) {
        const first = [...selected][0];
        selected.delete(first);
        const other = document.getElementById(`cmp-${first}`);
        if (other) other.checked = false;
      }
      updateCompare();
    });
    const swatch = colors.get(String(o.sessionId));
    list.append(h('li', { class: 'observation', dataset: { session: o.sessionId } },
      thumbnailFigure(s, o.stampNs),
      h('div', { class: 'obs-text' },
        h('a', { href: `#/sessions/${o.sessionId}`, class: 'strong' },
          swatch ? h('span', { class: 'swatch', style: { background: cssColor(swatch) }, 'aria-hidden': 'true' }) : null,
          o.sessionName),
        h('div', { dataset: { field: 'date' } }, fmtDate(o.captureTime)),
        h('div', { class: 'muted small' }, `${fmtNumber(o.distanceM, 1)} m away · `,
          o.inCameraView ? 'the place is in the picture' : (s && s.imageCount ? 'nearby, looking elsewhere' : 'lidar only')),
        h('label', { class: 'small', for: `cmp-${o.sessionId}` }, box, ' compare'))));
  }
  const body = [];
  if (observations.length === 0) {
    body.push(h('p', { class: 'empty', id: 'no-observations' }, `No placed session has a keyframe within ${p.radius} m of this place. Try a larger radius, or click nearer a trajectory.`));
  } else {
    body.push(h('p', { class: 'small', id: 'observation-count' }, `${observations.length} session${observations.length === 1 ? '' : 's'} saw it, oldest first.`), list);
    if (observations.length >= 2) body.push(h('p', null, compareLink));
  }
  const changes = h('section', { class: 'changes', id: 'place-changes' });
  const timeline = h('section', { class: 'timeline-chart', id: 'place-timeline' });
  panel.lastChild.replaceWith(...body, changes, timeline);
  await Promise.all([renderChanges(changes, asset, p, signal), renderTimeline(timeline, asset, p, signal)]);
}

function radiusSelect(value, onRadius) {
  const sel = h('select', { id: 'place-radius', 'aria-label': 'Search radius' },
    [2, 5, 10, 20, 50].map((r) => h('option', { value: r, selected: r === value }, `${r} m`)));
  sel.addEventListener('change', () => onRadius(Number(sel.value)));
  return sel;
}

// ---- change detection (issue "What changed"), when the server has it

function placeQuery(asset, p) {
  return { asset, x: p.x, y: p.y, z: p.z, radiusM: p.radius };
}

/// A section filled by `rpc` when the server has it ("not available" otherwise): the RPC's
/// REST route is called with the place and `draw(reply)` renders the answer.
async function renderOptional(section, { title, rpc, missing, asset, p, signal, draw, params = placeQuery(asset, p) }) {
  section.append(h('h3', null, title));
  if (!(await hasRpc(rpc))) {
    section.append(h('p', { class: 'muted', dataset: { available: 'false' } }, missing));
    return;
  }
  try {
    const route = await routeOf(rpc);
    const reply = await get(fillPath(route.path, { asset }) + query(withoutPathFields(route.path, params)), { signal });
    const out = draw(reply);
    out.dataset.available = 'true';
    section.append(out);
  } catch (e) {
    if (e.name !== 'AbortError') section.append(errorBox(describeError(e)));
  }
}

function renderChanges(section, asset, p, signal) {
  return renderOptional(section, {
    title: 'Changes near the place', rpc: 'ListChanges', missing: 'Change detection is not available on this server.', asset, p, signal,
    // ListChanges selects by a box (asset frame): the cube of half-size `radius` around the place.
    params: {
      asset,
      'region.min.x': p.x - p.radius, 'region.min.y': p.y - p.radius, 'region.min.z': p.z - p.radius,
      'region.max.x': p.x + p.radius, 'region.max.y': p.y + p.radius, 'region.max.z': p.z + p.radius,
    },
    draw: (reply) => {
      const changes = reply.changes || [];
      if (!changes.length) return h('p', { class: 'muted' }, 'No significant change found here.');
      return h('ul', { class: 'change-list' }, changes.map((c) => h('li', null,
        h('strong', null, String(c.kind || 'change').toLowerCase().replace(/^change_kind_/, '')), ' ',
        c.maxDepthM !== undefined ? `${fmtNumber(Number(c.maxDepthM) * 1000, 0)} mm` : '', ' ',
        c.areaM2 !== undefined ? `· ${fmtNumber(c.areaM2, 2)} m²` : '', ' ',
        c.sessionId ? h('a', { href: `#/sessions/${c.sessionId}` }, `session ${c.sessionId}`) : null)));
    },
  });
}

function withoutPathFields(template, fields) {
  const out = { ...fields };
  for (const m of template.matchAll(/\{([^}=]+)/g)) delete out[m[1]];
  return out;
}

function renderTimeline(section, asset, p, signal) {
  return renderOptional(section, {
    title: 'Timeline of the place', rpc: 'GetTimeline', missing: 'Per-place timelines are not available on this server.', asset, p, signal,
    // The surface within 0.3 m of the place (the search radius is for cameras, metres to tens of metres).
    params: { asset, x: p.x, y: p.y, z: p.z, radiusM: Math.min(p.radius, 0.3) },
    draw: timelineChart,
  });
}

/// Distance (mm) against capture date, with the level of detection as a band and the rate.
export function timelineChart(reply) {
  const points = (reply.points || reply.entries || []).map((e) => ({
    t: Date.parse(e.captureTime), d: Number(e.distanceM || 0) * 1000, lod: Number(e.lodM || 0) * 1000,
    observed: e.observed !== false,
  })).filter((e) => e.observed && isFinite(e.t));
  if (points.length < 2) return h('p', { class: 'muted' }, 'Fewer than two sessions saw this place: no trend yet.');
  const W = 320, H = 160, m = { l: 44, r: 10, t: 10, b: 26 };
  const t0 = Math.min(...points.map((q) => q.t)), t1 = Math.max(...points.map((q) => q.t));
  const dMax = Math.max(1, ...points.map((q) => Math.abs(q.d) + q.lod));
  const X = (t) => m.l + (t1 > t0 ? (t - t0) / (t1 - t0) : 0.5) * (W - m.l - m.r);
  const Y = (d) => m.t + (1 - (d + dMax) / (2 * dMax)) * (H - m.t - m.b);
  const ns = 'http://www.w3.org/2000/svg';
  const el = (tag, attrs) => {
    const e = document.createElementNS(ns, tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    return e;
  };
  const svg = el('svg', { viewBox: `0 0 ${W} ${H}`, class: 'chart', role: 'img', 'aria-label': 'Surface distance from the first session against capture date' });
  svg.append(el('line', { x1: m.l, x2: W - m.r, y1: Y(0), y2: Y(0), class: 'axis' }));
  for (const q of points) {
    svg.append(el('line', { x1: X(q.t), x2: X(q.t), y1: Y(q.d - q.lod), y2: Y(q.d + q.lod), class: 'lod' }));
    svg.append(el('circle', { cx: X(q.t), cy: Y(q.d), r: 3.5, class: 'dot' }));
  }
  const label = (x, y, text, anchor = 'start') => {
    const t = el('text', { x, y, 'text-anchor': anchor, class: 'tick' });
    t.textContent = text;
    svg.append(t);
  };
  label(m.l - 4, Y(dMax) + 8, `+${dMax.toFixed(0)} mm`, 'end');
  label(m.l - 4, Y(-dMax), `−${dMax.toFixed(0)} mm`, 'end');
  label(m.l, H - 6, fmtDate(new Date(t0).toISOString()));
  label(W - m.r, H - 6, fmtDate(new Date(t1).toISOString()), 'end');
  const rate = reply.rateMmPerYear !== undefined ? `trend ${fmtNumber(reply.rateMmPerYear, 1)} mm/year` : '';
  return h('figure', { class: 'chart-box' }, svg, rate ? h('figcaption', null, rate, reply.significant === false ? ' (not significant)' : '') : null);
}
