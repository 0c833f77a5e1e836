// Asset: the top-down map (points from every placed session, trajectories by capture date,
// toggles), the session timeline with state and alignment quality, click-a-place, uploads.
import { allows, caller, describeError, get, getAll, notAllowedText, post, query } from './api.js';
import { MapView } from './map.js';
import { renderPlace } from './place.js';
import { sessionEntries, tarBlob, uploadTar } from './upload.js';
import { summarise, stateCounts } from './view_assets.js';
import {
  add, HEIGHT_STOPS, cssColor, errorBox, fmtBytes, fmtDate, fmtNumber, h, isPlaced, mapLimit, plural,
  progressBar, rampColor, sessionColors, sessionState, stateBadge,
} from './ui.js';

export const name = 'asset';

const MAX_TRAJECTORY_VERTICES = 3000;

export async function render(main, where, { signal }) {
  const assetName = where.parts[1];
  const enc = encodeURIComponent(assetName);
  const [asset, sessions, who] = await Promise.all([
    get(`/v1/assets/${enc}`, { signal }),
    getAll(`/v1/assets/${enc}/sessions`, 'sessions', { signal }),
    caller().catch(() => null),
  ]);
  document.title = `${asset.displayName || asset.name} · vlma`;
  const colors = sessionColors(sessions);
  const summary = summarise(sessions);

  const placePanel = h('section', { class: 'panel place', id: 'place', 'aria-labelledby': 'place-title', hidden: true });
  let place = null;
  const map = new MapView({ asset: assetName, onPlace: (p) => choosePlace(p.x, p.y, null, place ? place.radius : 5) });
  signal.addEventListener('abort', () => map.destroy());

  // ---- header and toolbar
  add(main,
    h('nav', { class: 'crumbs', 'aria-label': 'Breadcrumb' }, h('a', { href: '#/' }, 'Assets'), ' / ', asset.name),
    h('div', { class: 'title-row' },
      h('h1', null, asset.displayName || asset.name),
      h('div', { class: 'asset-facts', id: 'asset-facts' },
        h('span', { dataset: { field: 'sessions' } }, plural(sessions.length, 'session')), ' · ',
        h('span', null, 'first ', h('span', { dataset: { field: 'first' } }, fmtDate(summary.first))), ' · ',
        h('span', null, 'last ', h('span', { dataset: { field: 'last' } }, fmtDate(summary.last))), ' ',
        stateCounts(summary.counts))),
    asset.description ? h('p', { class: 'description' }, asset.description) : null);

  const toolbar = toolbarOf(map);
  const mapStatus = h('p', { class: 'muted small', id: 'map-note', 'aria-live': 'polite' }, 'Loading the map…');
  const sessionList = h('ul', { class: 'session-list', id: 'session-list' });
  const timeline = h('div', { class: 'timeline', id: 'timeline', role: 'list', 'aria-label': 'Sessions by capture date' });
  main.append(
    h('div', { class: 'asset-layout' },
      h('section', { class: 'map-area', 'aria-label': 'Map' }, toolbar, map.element, mapStatus, legendOf(sessions)),
      h('aside', { class: 'side' },
        h('section', { class: 'panel', 'aria-labelledby': 'sessions-title' },
          h('div', { class: 'panel-head row' }, h('h2', { id: 'sessions-title' }, 'Sessions'),
            h('span', { class: 'row' },
              h('button', { type: 'button', class: 'secondary small', id: 'show-all', onclick: () => setAll(true) }, 'Show all'),
              h('button', { type: 'button', class: 'secondary small', id: 'hide-all', onclick: () => setAll(false) }, 'Hide all'))),
          sessions.length ? sessionList : h('p', { class: 'empty', id: 'no-sessions' }, 'No sessions yet. Upload one below or with ', h('code', null, `vlma upload DIR --asset ${asset.name}`), '.')),
        placePanel,
        allows(who, 'uploader') ? uploadPanel(asset.name)
          : h('section', { class: 'panel', id: 'upload-not-allowed', 'aria-labelledby': 'upload-title' },
            h('h2', { id: 'upload-title' }, 'Upload a session'), h('p', { class: 'muted' }, notAllowedText(who, 'upload sessions', 'uploader'))))),
    h('section', { class: 'panel', 'aria-labelledby': 'timeline-title' }, h('h2', { id: 'timeline-title' }, 'Timeline'), timeline));

  // ---- sessions: list with toggles, timeline
  const quality = new Map();
  const rows = new Map();
  for (const s of sessions) {
    const id = String(s.sessionId);
    const box = h('input', {
      type: 'checkbox', id: `show-${id}`, checked: isPlaced(s.state), disabled: !isPlaced(s.state), dataset: { session: id },
      'aria-label': isPlaced(s.state) ? `Show ${s.name} on the map` : `${s.name} is not placed in the asset frame`,
    });
    box.addEventListener('change', () => map.setVisible(id, box.checked));
    const q = h('span', { class: 'quality small', dataset: { field: 'quality' } });
    const row = h('li', { dataset: { session: id, state: sessionState(s.state).name } },
      h('label', { class: 'toggle', for: `show-${id}`, title: isPlaced(s.state) ? 'Show on the map' : 'Not placed in the asset frame' },
        box, h('span', { class: 'swatch', style: { background: cssColor(colors.get(id)) }, 'aria-hidden': 'true' })),
      h('div', { class: 'session-text' },
        h('a', { href: `#/sessions/${id}`, class: 'strong session-link' }, s.name),
        h('div', { class: 'small' }, h('span', { dataset: { field: 'date' } }, fmtDate(s.captureTime)), ' · ', stateBadge(s.state), ' ', q),
        h('div', { class: 'muted small' }, `${fmtNumber(s.imageCount)} images · ${fmtNumber(s.scanCount)} scans · ${fmtBytes(s.sizeBytes)}`)));
    rows.set(id, { row, box, q });
    sessionList.append(row);
  }
  drawTimeline(timeline, sessions, colors, quality);

  function setAll(visible) {
    for (const [id, r] of rows) {
      if (r.box.disabled) continue;
      r.box.checked = visible;
      map.setVisible(id, visible);
    }
  }

  // ---- the place panel
  async function choosePlace(x, y, z, radius) {
    if (z === null || z === undefined) z = heightFor(x, y);
    place = { x, y, z, radius };
    map.setPlace(place);
    placePanel.hidden = false;
    history.replaceState(null, '', `#/assets/${enc}${query({ place: `${x.toFixed(3)},${y.toFixed(3)},${z.toFixed(3)}`, r: radius })}`);
    await renderPlace(placePanel, {
      asset: assetName, place, sessions, colors, signal,
      onRadius: (r) => choosePlace(place.x, place.y, place.z, r),
    });
  }

  /// The place's height: that of the nearest trajectory (people stand where sensors were),
  /// else the highest map point nearby, else 0.
  const trajectories = [];
  function heightFor(x, y) {
    let best = null, bestD = 15 ** 2;
    for (const t of trajectories) {
      if (!t.visible) continue;
      for (let i = 0; i < t.xyz.length; i += 3) {
        const d = (t.xyz[i] - x) ** 2 + (t.xyz[i + 1] - y) ** 2;
        if (d < bestD) { bestD = d; best = t.xyz[i + 2]; }
      }
    }
    if (best !== null) return best;
    const z = map.heightNear(x, y, 2);
    return z === null ? 0 : z;
  }

  // ---- data that arrives later: map index, trajectories, alignment quality
  const placed = sessions.filter((s) => isPlaced(s.state));
  const mapReady = map.load().then((index) => {
    mapStatus.textContent = index.levels
      ? `${fmtNumber(index.pointCount)} map points from ${plural(index.sessions.length, 'placed session')} at ${index.baseVoxelM} m; drawn within a budget of 1 M points. Click the map to see who saw a place.`
      : 'No map points yet: the map shows sessions once one is placed in the asset frame.';
  }, (e) => { mapStatus.replaceChildren(errorBox(`The map could not be loaded: ${describeError(e)}`)); });
  await mapLimit(placed, 2, async (s) => {
    const t = await get(`/v1/sessions/${s.sessionId}/trajectory${query({ frame: 'asset' })}`, { signal });
    trajectories.push({ id: String(s.sessionId), name: s.name, color: colors.get(String(s.sessionId)), visible: true, xyz: decimate(t.samples || []) });
    map.setSessions([...trajectories]);
  });
  if (!placed.length) map.setSessions([]);
  map.canvas.dataset.trajectories = String(trajectories.length);
  await mapReady;
  if (!map.view || trajectories.length) map.fit();
  const initial = where.query.get('place');
  if (initial) {
    const [x, y, z] = initial.split(',').map(Number);
    if ([x, y, z].every(isFinite)) choosePlace(x, y, z, Number(where.query.get('r')) || 5);
  }
  // Quality of aligned sessions (their alignment reports), a few at a time, after the map.
  mapLimit(sessions.filter((s) => s.state === 'SESSION_STATE_ALIGNED').slice(0, 60), 2, async (s) => {
    if (signal.aborted) return;
    try {
      const a = await get(`/v1/sessions/${s.sessionId}/alignment`, { signal });
      const q = a.quality || {};
      quality.set(String(s.sessionId), q);
      rows.get(String(s.sessionId)).q.textContent = `· ${q.acceptedMatches || 0} matches, ${fmtNumber(Number(q.translationResidualRmsM || 0) * 100, 1)} cm rms`;
    } catch (_) { /* the list still shows the state */ }
  }).then(() => { if (!signal.aborted) drawTimeline(timeline, sessions, colors, quality); });
}

function decimate(samples) {
  const step = Math.max(1, Math.ceil(samples.length / MAX_TRAJECTORY_VERTICES));
  const out = [];
  for (let i = 0; i < samples.length; i += step) {
    const p = samples[i].pose || {};
    out.push(p.x || 0, p.y || 0, p.z || 0);
  }
  const last = samples.length ? samples[samples.length - 1].pose || {} : null;
  if (last && (samples.length - 1) % step) out.push(last.x || 0, last.y || 0, last.z || 0);
  return new Float64Array(out);
}

function toolbarOf(map) {
  const radio = (value, label, checked) => h('label', { class: 'seg' },
    h('input', { type: 'radio', name: 'color-mode', value, checked, onchange: () => map.setColorMode(value) }), label);
  const check = (id, label, fn) => {
    const box = h('input', { type: 'checkbox', id, checked: true });
    box.addEventListener('change', () => fn(box.checked));
    return h('label', { for: id }, box, ' ', label);
  };
  return h('div', { class: 'toolbar', role: 'group', 'aria-label': 'Map display' },
    h('fieldset', { class: 'segmented' }, h('legend', null, 'Colour points by'), radio('height', 'height', true), radio('session', 'session', false)),
    check('show-points', 'Points', (v) => map.setShowPoints(v)),
    check('show-trajectories', 'Trajectories', (v) => map.setShowTrajectories(v)));
}

function legendOf(sessions) {
  const times = sessions.map((s) => s.captureTime).filter(Boolean).sort();
  const gradient = (stops) => `linear-gradient(to right, ${stops.map((c) => cssColor(c)).join(', ')})`;
  const dateStops = [0, 0.2, 0.4, 0.6, 0.8, 1].map((t) => rampColor(t));
  return h('div', { class: 'legend', id: 'legend' },
    h('div', null, h('span', { class: 'small' }, 'Trajectories by capture date: '),
      h('span', { class: 'ramp', style: { background: gradient(dateStops) }, 'aria-hidden': 'true' }),
      h('span', { class: 'small' }, ` ${fmtDate(times[0])} → ${fmtDate(times[times.length - 1])}`)),
    h('div', null, h('span', { class: 'small' }, 'Points by height: '),
      h('span', { class: 'ramp', style: { background: gradient(HEIGHT_STOPS) }, 'aria-hidden': 'true' }),
      h('span', { class: 'small' }, ' low → high')));
}

/// Sessions on a time axis; markers that would overlap stack into rows.
function drawTimeline(el, sessions, colors, quality) {
  el.replaceChildren();
  if (!sessions.length) {
    el.append(h('p', { class: 'muted' }, 'No sessions yet.'));
    return;
  }
  const times = sessions.map((s) => Date.parse(s.captureTime) || 0);
  const t0 = Math.min(...times), t1 = Math.max(...times);
  const span = Math.max(1, t1 - t0);
  const pos = (t) => (t1 > t0 ? 3 + 94 * (t - t0) / span : 50);
  const strip = h('div', { class: 'tl-strip' });
  const lastInRow = [];
  let rowsUsed = 1;
  sessions.forEach((s, i) => {
    const x = pos(times[i]);
    let row = 0;
    while (lastInRow[row] !== undefined && x - lastInRow[row] < 2.2) row++;
    lastInRow[row] = x;
    rowsUsed = Math.max(rowsUsed, row + 1);
    const st = sessionState(s.state);
    const q = quality.get(String(s.sessionId));
    const qText = q ? `, ${q.acceptedMatches || 0} accepted matches, ${fmtNumber(Number(q.translationResidualRmsM || 0) * 100, 1)} cm fit residual` : '';
    strip.append(h('a', {
      href: `#/sessions/${s.sessionId}`, role: 'listitem', class: `tl-mark state-${st.name}`,
      style: { left: `${x}%`, top: `${row * 24}px`, background: cssColor(colors.get(String(s.sessionId))) },
      title: `${s.name}: ${fmtDate(s.captureTime)}, ${st.label.toLowerCase()}${qText}`,
      'aria-label': `${s.name}, ${fmtDate(s.captureTime)}, ${st.label}${qText}`,
      dataset: { session: s.sessionId, state: st.name, date: fmtDate(s.captureTime) },
    }, h('span', { 'aria-hidden': 'true' }, st.glyph)));
  });
  strip.style.height = `${rowsUsed * 24 + 4}px`;
  // Names and quality under the marks, where they do not run into each other.
  const labels = h('div', { class: 'tl-labels' });
  let lastLabel = -Infinity;
  sessions.forEach((s, i) => {
    const x = pos(times[i]);
    if (x - lastLabel < 12) return;
    lastLabel = x;
    const q = quality.get(String(s.sessionId));
    labels.append(h('span', { style: { left: `${x}%` }, class: `small${x > 85 ? ' end' : ''}` }, h('span', { class: 'strong' }, s.name),
      q ? h('span', { class: 'muted' }, ` ${q.acceptedMatches || 0} matches · ${fmtNumber(Number(q.translationResidualRmsM || 0) * 100, 1)} cm`) : null));
  });
  const axis = h('div', { class: 'tl-axis' });
  for (const f of [0, 0.25, 0.5, 0.75, 1]) {
    if (t1 === t0 && f !== 0.5) continue;
    axis.append(h('span', { style: { left: `${3 + 94 * f}%` } }, fmtDate(new Date(t0 + f * (t1 - t0)).toISOString())));
  }
  el.append(strip, labels, axis, h('p', { class: 'muted small tl-key' }, '★ root · ● aligned · ○ pending · ◌ no overlap · ✕ failed. Colour = capture date, as on the map.'));
}

function uploadPanel(assetName) {
  const folder = h('input', { type: 'file', id: 'upload-folder', webkitdirectory: true, multiple: true });
  const tarInput = h('input', { type: 'file', id: 'upload-tar', accept: '.tar,application/x-tar' });
  const nameInput = h('input', { id: 'upload-name', required: true, placeholder: 'visit-2026-05', autocomplete: 'off' });
  const status = h('div', { id: 'upload-status', 'aria-live': 'polite' });
  const button = h('button', { type: 'submit', id: 'upload-start' }, 'Upload');
  const guessName = (n) => { if (!nameInput.value && n) nameInput.value = n.replace(/\.tar$/, '').replace(/[^A-Za-z0-9._-]/g, '-').slice(0, 128); };
  folder.addEventListener('change', () => { tarInput.value = ''; const f = folder.files[0]; guessName(f && (f.webkitRelativePath || '').split('/')[0]); });
  tarInput.addEventListener('change', () => { folder.value = ''; guessName(tarInput.files[0] && tarInput.files[0].name); });
  const form = h('form', { class: 'panel upload', id: 'upload' },
    h('h2', null, 'Upload a session'),
    h('p', { class: 'muted small' }, 'Choose a session folder (trajectory.tum, calibration.yaml, images/, scans/…) or its .tar. It is checked and archived by the server; then align it.'),
    h('label', { for: 'upload-folder' }, 'Session folder'), folder,
    h('label', { for: 'upload-tar' }, 'or a .tar of it'), tarInput,
    h('label', { for: 'upload-name' }, 'Session name'), nameInput,
    h('div', { class: 'row' }, button), status);
  form.addEventListener('submit', async (e) => {
    e.preventDefault();
    let blob, skipped = [];
    if (tarInput.files.length) {
      blob = tarInput.files[0];
    } else if (folder.files.length) {
      const picked = sessionEntries(folder.files);
      if (!picked.entries.length) { status.replaceChildren(errorBox('That folder has no session files (trajectory.tum, scans/…).')); return; }
      skipped = picked.skipped;
      blob = tarBlob(picked.entries);
    } else {
      status.replaceChildren(errorBox('Choose a session folder or a .tar first.'));
      return;
    }
    button.disabled = true;
    const bar = progressBar(0, 'upload progress');
    const text = h('span', { class: 'small', id: 'upload-phase' });
    status.replaceChildren(bar, text);
    try {
      const session = await uploadTar({
        asset: assetName, name: nameInput.value.trim(), blob,
        onProgress: ({ phase, sent, total }) => {
          const pct = total ? (100 * sent) / total : 0;
          bar.firstChild.style.width = `${phase === 'hashing' ? 0 : pct}%`;
          bar.setAttribute('aria-valuenow', String(Math.round(pct)));
          text.textContent = phase === 'hashing' ? 'Computing the checksum…' : phase === 'committing'
            ? 'Sent. The server is verifying and archiving the session…' : `Sending ${fmtBytes(sent)} of ${fmtBytes(total)}`;
        },
      });
      const align = h('button', { type: 'button', id: 'upload-align' }, 'Align it now');
      align.addEventListener('click', async () => {
        align.disabled = true;
        try {
          const job = await post(`/v1/sessions/${session.sessionId}:align`, {});
          location.hash = `#/sessions/${session.sessionId}?job=${job.jobId}`;
        } catch (err) { status.append(errorBox(describeError(err))); align.disabled = false; }
      });
      status.replaceChildren(h('p', { id: 'upload-done' }, 'Archived as ', h('a', { href: `#/sessions/${session.sessionId}`, id: 'upload-session' }, `session ${session.sessionId} (${session.name})`),
        ` · ${stateBadge(session.state).textContent}`, skipped.length ? ` · ${skipped.length} files outside the session layout were left out` : ''), align);
    } catch (err) {
      status.replaceChildren(errorBox(describeError(err)));
    } finally {
      button.disabled = false;
    }
  });
  return form;
}
