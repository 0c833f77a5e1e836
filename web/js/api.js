// The REST API of vlma-server, as every other client uses it (proto/vlma/v1/vlma.proto):
// JSON bodies with Content-Type: application/json, `Authorization: Bearer <token>` when the
// user signed in (the token lives in sessionStorage: this tab only), errors turned into
// messages a person understands.

const TOKEN_KEY = 'vlma.token';
const MAX_PARALLEL = 3; // the server serves a few connections at a time; streams come on top

export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY) || '';
}

export function setToken(token) {
  if (token) sessionStorage.setItem(TOKEN_KEY, token);
  else sessionStorage.removeItem(TOKEN_KEY);
  window.dispatchEvent(new CustomEvent('vlma-token'));
}

export class ApiError extends Error {
  constructor(httpStatus, grpcStatus, serverMessage, method, path) {
    super(serverMessage || `HTTP ${httpStatus}`);
    this.httpStatus = httpStatus;  // 0 = no answer
    this.grpcStatus = grpcStatus || '';
    this.serverMessage = serverMessage || '';
    this.method = method;
    this.path = path;
  }
  get needsSignIn() { return this.httpStatus === 401; }
  get forbidden() { return this.httpStatus === 403; }
}

/// A sentence for people: what went wrong and what to do.
export function describeError(err) {
  if (!(err instanceof ApiError)) return err && err.message ? err.message : String(err);
  const m = err.serverMessage;
  switch (err.httpStatus) {
    case 0: return 'The server did not answer. Is vlma-server running and reachable from this computer?';
    case 401: return 'This server needs you to sign in with an access token' + (m ? ` (${m}).` : '.');
    case 403: return 'Your token is not allowed to do this' + (m ? `: ${m}.` : '.') + ' Ask an administrator for a token with the right role.';
    case 404: return m ? capitalise(m) + '.' : 'Not found.';
    case 409: return m ? capitalise(m) + '.' : 'That conflicts with the current state; reload and try again.';
    case 413: return 'That is too large for the server' + (m ? ` (${m}).` : '.');
    case 415: return 'The server refused the request format (it wants JSON).';
    case 429: return 'The server is busy (too many requests or streams); try again in a moment.';
    case 503: return 'The server is not ready or is shutting down; try again in a moment.';
    default: return m ? capitalise(m) + '.' : `The server answered HTTP ${err.httpStatus}.`;
  }
}

function capitalise(s) {
  return s ? s[0].toUpperCase() + s.slice(1) : s;
}

// ---- a small request limiter, so a page never holds every server connection

let active = 0;
const waiting = [];

async function limited(fn) {
  if (active >= MAX_PARALLEL) await new Promise((resolve) => waiting.push(resolve));
  active++;
  try {
    return await fn();
  } finally {
    active--;
    const next = waiting.shift();
    if (next) next();
  }
}

function headers(hasBody) {
  const h = { Accept: 'application/json' };
  if (hasBody) h['Content-Type'] = 'application/json';
  const token = getToken();
  if (token) h.Authorization = `Bearer ${token}`;
  return h;
}

async function errorOf(res, method, path) {
  let body = null;
  try { body = await res.json(); } catch (_) { /* not JSON */ }
  const err = new ApiError(res.status, body && body.status, body && body.message, method, path);
  // 401: no or a bad token; 403: a token whose role or assets do not allow this. Both
  // offer to sign in (again, with another token).
  if (err.needsSignIn || err.forbidden) window.dispatchEvent(new CustomEvent('vlma-signin-needed', { detail: describeError(err) }));
  return err;
}

/// One call: resolves to the parsed JSON reply, rejects with an ApiError.
export function call(method, path, body, { signal } = {}) {
  return limited(async () => {
    let res;
    try {
      res = await fetch(path, {
        method,
        headers: headers(body !== undefined),
        body: body === undefined ? undefined : JSON.stringify(body),
        signal,
        credentials: 'omit',
        cache: 'no-store',
      });
    } catch (e) {
      if (e.name === 'AbortError') throw e;
      throw new ApiError(0, 'UNAVAILABLE', e.message, method, path);
    }
    if (!res.ok) throw await errorOf(res, method, path);
    const text = await res.text();
    return text ? JSON.parse(text) : {};
  });
}

export const get = (path, options) => call('GET', path, undefined, options);
export const post = (path, body, options) => call('POST', path, body === undefined ? {} : body, options);

/// Every page of a List RPC: `key` names the repeated field.
export async function getAll(path, key, { pageSize = 500, signal } = {}) {
  const out = [];
  let token = '';
  const sep = path.includes('?') ? '&' : '?';
  for (let page = 0; page < 1000; page++) {
    const q = `${sep}pageSize=${pageSize}` + (token ? `&pageToken=${encodeURIComponent(token)}` : '');
    const reply = await get(path + q, { signal });
    out.push(...(reply[key] || []));
    token = reply.nextPageToken || '';
    if (!token) break;
  }
  return out;
}

/// A server-streaming route (newline-delimited JSON): calls onMessage for each object.
/// Resolves when the stream ends; rejects with an ApiError (also for an in-stream error).
export async function stream(path, onMessage, { signal } = {}) {
  let res;
  try {
    res = await fetch(path, { headers: headers(false), signal, credentials: 'omit', cache: 'no-store' });
  } catch (e) {
    if (e.name === 'AbortError') throw e;
    throw new ApiError(0, 'UNAVAILABLE', e.message, 'GET', path);
  }
  if (!res.ok) throw await errorOf(res, 'GET', path);
  const reader = res.body.getReader();
  const decoder = new TextDecoder();
  let buffer = '';
  for (;;) {
    const { value, done } = await reader.read();
    if (value) buffer += decoder.decode(value, { stream: true });
    let nl;
    while ((nl = buffer.indexOf('\n')) >= 0) {
      const line = buffer.slice(0, nl).trim();
      buffer = buffer.slice(nl + 1);
      if (!line) continue;
      const msg = JSON.parse(line);
      if (msg.error) throw new ApiError(500, msg.error.status, msg.error.message, 'GET', path);
      onMessage(msg);
    }
    if (done) return;
  }
}

// ---- what this server offers (GetServerInfo), so features are shown, not probed

let infoPromise = null;

export function serverInfo() {
  if (!infoPromise) {
    infoPromise = get('/v1/info').catch((e) => {
      infoPromise = null;
      throw e;
    });
  }
  return infoPromise;
}

window.addEventListener('vlma-token', () => { infoPromise = null; });

const ROLES = ['TOKEN_ROLE_READER', 'TOKEN_ROLE_UPLOADER', 'TOKEN_ROLE_ADMIN'];

/// Who this tab is to the server (GetServerInfo's caller: {authenticated, tokenName, role,
/// assets}), or null when the server does not say (then the server's 403 decides).
export async function caller() {
  const info = await serverInfo();
  return info.caller || null;
}

/// True when `who` (from caller()) has at least `role` ('uploader' or 'admin'). Unknown
/// callers are allowed: the control stays and the server's answer is shown.
export function allows(who, role) {
  if (!who || !who.role) return true;
  return ROLES.indexOf(who.role) >= ROLES.indexOf(`TOKEN_ROLE_${role.toUpperCase()}`);
}

/// "reader", "uploader", "admin".
export function roleName(who) {
  return who && who.role ? who.role.replace('TOKEN_ROLE_', '').toLowerCase() : '';
}

/// A paragraph saying what the caller's token cannot do here and how to do it.
export function notAllowedText(who, what, role) {
  const name = who && who.tokenName ? `"${who.tokenName}" ` : '';
  return `Your token ${name}is a ${roleName(who)} token: it cannot ${what}. Sign in with an ${role} token to do that.`;
}

/// True when the server has the RPC (by name, e.g. "ListChanges").
export async function hasRpc(name) {
  const info = await serverInfo();
  return (info.rpcs || []).includes(name);
}

/// The REST route of an RPC ({httpMethod, path}) or null.
export async function routeOf(name) {
  const info = await serverInfo();
  return (info.routes || []).find((r) => r.rpc.endsWith('/' + name)) || null;
}

/// Fills a path template ("/v1/assets/{asset}/changes") from `fields`.
export function fillPath(template, fields) {
  return template.replace(/\{([^}=]+)(=[^}]*)?\}/g, (_, name) => {
    const key = name.replace(/_([a-z])/g, (m, c) => c.toUpperCase());
    const v = fields[name] !== undefined ? fields[name] : fields[key];
    if (v === undefined) throw new Error(`no value for {${name}}`);
    return encodeURIComponent(String(v));
  });
}

export function query(params) {
  const parts = [];
  for (const [k, v] of Object.entries(params)) {
    if (v === undefined || v === null || v === '') continue;
    if (Array.isArray(v)) for (const item of v) parts.push(`${encodeURIComponent(k)}=${encodeURIComponent(item)}`);
    else parts.push(`${encodeURIComponent(k)}=${encodeURIComponent(v)}`);
  }
  return parts.length ? '?' + parts.join('&') : '';
}

/// base64 (protobuf JSON bytes) -> Uint8Array.
export function decodeBase64(text) {
  const bin = atob(text || '');
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}

export function encodeBase64(bytes) {
  let bin = '';
  const step = 0x8000;
  for (let i = 0; i < bytes.length; i += step) bin += String.fromCharCode.apply(null, bytes.subarray(i, i + step));
  return btoa(bin);
}
