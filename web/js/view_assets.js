// Assets: every asset with its sessions' count, first and last inspection and state counts.
import { describeError, getAll, post } from './api.js';
import { SESSION_STATES, errorBox, fmtDate, h, mapLimit, sessionState, table } from './ui.js';

export const name = 'assets';

/// Per asset: its sessions summarised (first/last capture, count per state).
export function summarise(sessions) {
  const counts = {};
  let first = null, last = null;
  for (const s of sessions) {
    const st = sessionState(s.state).name;
    counts[st] = (counts[st] || 0) + 1;
    if (s.captureTime && (!first || s.captureTime < first)) first = s.captureTime;
    if (s.captureTime && (!last || s.captureTime > last)) last = s.captureTime;
  }
  return { counts, first, last };
}

export function stateCounts(counts) {
  const order = ['root', 'aligned', 'pending', 'no_overlap', 'failed', 'unknown'];
  const chips = [];
  for (const key of order) {
    if (!counts[key]) continue;
    const info = Object.values(SESSION_STATES).find((s) => s.name === key);
    chips.push(h('span', { class: `badge state-${key}`, dataset: { state: key, count: counts[key] } },
      h('span', { 'aria-hidden': 'true' }, info.glyph), ` ${counts[key]} ${info.label.toLowerCase()}`));
  }
  return chips.length ? h('span', { class: 'chips' }, chips) : h('span', { class: 'muted' }, 'no sessions');
}

function createForm(onCreated) {
  const status = h('div', { class: 'form-status', 'aria-live': 'polite' });
  const nameInput = h('input', { id: 'new-asset-name', name: 'name', required: true, pattern: '[a-z0-9][a-z0-9._\\-]{0,63}', placeholder: 'bridge-a12', autocomplete: 'off' });
  const display = h('input', { id: 'new-asset-display', name: 'displayName', placeholder: 'A12 river bridge', maxlength: 256 });
  const description = h('input', { id: 'new-asset-description', name: 'description', placeholder: 'optional', maxlength: 2000 });
  const form = h('form', { class: 'create', id: 'create-asset' },
    h('h2', null, 'New asset'),
    h('div', { class: 'grid3' },
      h('div', null, h('label', { for: 'new-asset-name' }, 'Name'), nameInput,
        h('small', { class: 'muted' }, 'lower-case letters, digits, . _ -')),
      h('div', null, h('label', { for: 'new-asset-display' }, 'Display name'), display),
      h('div', null, h('label', { for: 'new-asset-description' }, 'Description'), description)),
    h('div', { class: 'row' }, h('button', { type: 'submit' }, 'Create asset'), status));
  form.addEventListener('submit', async (e) => {
    e.preventDefault();
    status.textContent = 'Creating…';
    try {
      const asset = await post('/v1/assets', { name: nameInput.value.trim(), displayName: display.value.trim(), description: description.value.trim() });
      status.textContent = '';
      onCreated(asset);
    } catch (err) {
      status.replaceChildren(errorBox(describeError(err)));
    }
  });
  return form;
}

export async function render(main, _where, { signal, navigate }) {
  document.title = 'Assets · vlma';
  const assets = await getAll('/v1/assets', 'assets', { signal });
  const summaries = await mapLimit(assets, 2, async (a) => {
    if (!a.sessionCount) return summarise([]);
    return summarise(await getAll(`/v1/assets/${encodeURIComponent(a.name)}/sessions`, 'sessions', { signal }));
  });
  main.append(h('h1', null, 'Assets'));
  if (assets.length === 0) {
    main.append(h('div', { class: 'empty', id: 'no-assets' },
      h('p', null, h('strong', null, 'The archive is empty.')),
      h('p', null, 'Create an asset below (or with ', h('code', null, 'vlma create-asset NAME'), '), then upload its inspection sessions with ',
        h('code', null, 'vlma upload SESSION_DIR --asset NAME'), ' or from the asset\'s page.')));
  } else {
    const rows = assets.map((a, i) => {
      const s = summaries[i];
      return h('tr', { dataset: { asset: a.name } },
        h('td', null, h('a', { href: `#/assets/${encodeURIComponent(a.name)}`, class: 'strong' }, a.displayName || a.name),
          a.displayName ? h('div', { class: 'muted small' }, a.name) : null),
        h('td', { class: 'description' }, a.description || h('span', { class: 'muted' }, '—')),
        h('td', { class: 'num', dataset: { field: 'sessions' } }, String(a.sessionCount || 0)),
        h('td', { dataset: { field: 'first' } }, fmtDate(s.first)),
        h('td', { dataset: { field: 'last' } }, fmtDate(s.last)),
        h('td', { dataset: { field: 'states' } }, stateCounts(s.counts)));
    });
    main.append(table(['Asset', 'Description', 'Sessions', 'First inspection', 'Last inspection', 'States'], rows, { id: 'assets-table' }));
  }
  main.append(createForm((a) => navigate(`#/assets/${encodeURIComponent(a.name)}`)));
}
