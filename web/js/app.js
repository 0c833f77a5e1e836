// The vlma archive page: a hash router over the views, sign-in, notices.
import { caller, describeError, getToken, roleName, serverInfo, setToken } from './api.js';
import { clear, errorBox, h } from './ui.js';
import * as assets from './view_assets.js';
import * as asset from './view_asset.js';
import * as session from './view_session.js';
import * as compare from './view_compare.js';
import * as jobs from './view_jobs.js';

const main = document.getElementById('main');
let current = null; // {controller}

/// "#/assets/bridge?place=1,2,3" -> {parts: ['assets', 'bridge'], query: URLSearchParams}
function parseHash() {
  const raw = location.hash.replace(/^#\/?/, '');
  const q = raw.indexOf('?');
  const path = q >= 0 ? raw.slice(0, q) : raw;
  return {
    parts: path.split('/').filter(Boolean).map(decodeURIComponent),
    query: new URLSearchParams(q >= 0 ? raw.slice(q + 1) : ''),
  };
}

function pick({ parts }) {
  if (parts.length === 0) return [assets, 'assets'];
  if (parts[0] === 'assets' && parts.length === 2) return [asset, 'assets'];
  if (parts[0] === 'sessions' && parts.length === 2) return [session, 'assets'];
  if (parts[0] === 'compare') return [compare, 'assets'];
  if (parts[0] === 'jobs') return [jobs, 'jobs'];
  return [null, ''];
}

async function route() {
  if (current) current.controller.abort();
  const controller = new AbortController();
  current = { controller };
  const where = parseHash();
  const [view, nav] = pick(where);
  for (const a of document.querySelectorAll('[data-nav]')) {
    if (a.dataset.nav === nav) a.setAttribute('aria-current', 'page');
    else a.removeAttribute('aria-current');
  }
  clear(main);
  main.dataset.view = view ? view.name : 'none';
  main.removeAttribute('data-ready');
  if (!view) {
    document.title = 'Not found · vlma';
    main.append(h('h1', null, 'Page not found'), h('p', null, 'Nothing lives at this address. ', h('a', { href: '#/' }, 'Go to the assets.')));
    main.dataset.ready = 'true';
    return;
  }
  try {
    await view.render(main, where, { signal: controller.signal, navigate });
    if (!controller.signal.aborted) main.dataset.ready = 'true';
  } catch (e) {
    if (controller.signal.aborted || e.name === 'AbortError') return;
    clear(main);
    main.append(h('h1', null, 'Could not load this page'), errorBox(describeError(e)),
      h('p', null, h('button', { type: 'button', onclick: route }, 'Try again')));
    main.dataset.ready = 'error';
  }
}

export function navigate(hash, { replace = false } = {}) {
  if (replace) {
    history.replaceState(null, '', hash);
    route();
  } else if (location.hash === hash) {
    route();
  } else {
    location.hash = hash;
  }
}

// ---- notices (polite live region)

let noticeTimer = null;
export function notice(text, kind = 'info') {
  const el = document.getElementById('notice');
  el.textContent = text;
  el.dataset.kind = kind;
  el.hidden = !text;
  clearTimeout(noticeTimer);
  if (text && kind !== 'error') noticeTimer = setTimeout(() => { el.hidden = true; }, 6000);
}
window.addEventListener('vlma-notice', (e) => notice(e.detail.text, e.detail.kind));

// ---- sign-in

const dialog = document.getElementById('signin');

function renderAuth() {
  const box = clear(document.getElementById('auth'));
  if (getToken()) {
    const who = h('span', { class: 'muted small', id: 'signed-in' }, 'Signed in');
    box.append(who, ' ',
      h('button', { type: 'button', class: 'secondary small', id: 'signout', onclick: () => { setToken(''); route(); } }, 'Sign out'));
    caller().then((c) => {
      if (c && c.tokenName) who.textContent = `${c.tokenName} (${roleName(c)})`;
    }, () => {});
  } else {
    box.append(h('button', { type: 'button', class: 'secondary small', id: 'signin-open', onclick: () => openSignIn('') }, 'Sign in'));
  }
}

function openSignIn(reason) {
  document.getElementById('signin-why').textContent = reason ||
    'Paste an access token. It is kept for this browser tab only and sent with every request.';
  document.getElementById('signin-token').value = '';
  if (!dialog.open) dialog.showModal();
  document.getElementById('signin-token').focus();
}

document.getElementById('signin-form').addEventListener('submit', (e) => {
  e.preventDefault();
  const token = document.getElementById('signin-token').value.trim();
  if (!token) return;
  setToken(token);
  dialog.close();
  route();
});
document.getElementById('signin-cancel').addEventListener('click', () => dialog.close());
window.addEventListener('vlma-signin-needed', (e) => openSignIn(e.detail));
window.addEventListener('vlma-token', renderAuth);

async function showVersion() {
  try {
    const info = await serverInfo();
    document.getElementById('server-version').textContent = `vlma-server ${info.version}`;
  } catch (_) { /* shown by the view */ }
}

window.addEventListener('hashchange', route);
renderAuth();
route().then(() => { if (main.dataset.ready === 'true') showVersion(); });
