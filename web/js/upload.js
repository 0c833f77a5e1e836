// Uploading a session from the page: the chosen session folder (or its .tar) becomes a
// ustar archive, sent with the same resumable, checksummed REST calls the CLI makes
// (BeginUpload, UploadChunk with CRC-32, CommitUpload; proto "Uploads").
import { ApiError, encodeBase64, get, post } from './api.js';

const TOP_FILES = new Set(['trajectory.tum', 'calibration.yaml', 'metadata.yaml', 'ground_truth.tum']);
const DIRS = new Set(['images', 'scans']);
const CHUNK_BYTES = 1 << 20;
const MAX_BYTES = 2 * 1024 ** 3;  // what a tab can hash in memory; larger sessions: the CLI

/// The session-layout files of a folder chosen with <input webkitdirectory>: paths relative
/// to the session directory. Returns {entries: [{name, file}], skipped: [names]}.
export function sessionEntries(fileList) {
  const entries = [], skipped = [];
  for (const file of fileList) {
    const parts = (file.webkitRelativePath || file.name).split('/').filter(Boolean);
    const rel = parts.length > 1 ? parts.slice(1) : parts;  // drop the chosen folder's own name
    const name = rel.join('/');
    const ok = (rel.length === 1 && TOP_FILES.has(rel[0])) || (rel.length === 2 && DIRS.has(rel[0]) && !rel[1].startsWith('.'));
    (ok ? entries : skipped).push(ok ? { name, file } : name);
  }
  entries.sort((a, b) => (a.name < b.name ? -1 : a.name > b.name ? 1 : 0));
  return { entries, skipped };
}

function octal(value, width) {
  return value.toString(8).padStart(width - 1, '0') + '\0';
}

function writeText(block, offset, length, text) {
  for (let i = 0; i < Math.min(length, text.length); i++) block[offset + i] = text.charCodeAt(i) & 0xff;
}

/// One ustar header block (mode 0644, uid/gid 0, mtime 0: the same bytes for the same files).
function header(name, size) {
  if (!/^[\x20-\x7e]+$/.test(name)) throw new Error(`file name '${name}' has characters a tar header cannot hold`);
  let prefix = '', base = name;
  if (name.length > 100) {
    const cut = name.lastIndexOf('/', 155);
    if (cut < 0 || name.length - cut - 1 > 100) throw new Error(`file name '${name}' is too long for a tar header`);
    prefix = name.slice(0, cut);
    base = name.slice(cut + 1);
  }
  const b = new Uint8Array(512);
  writeText(b, 0, 100, base);
  writeText(b, 100, 8, octal(0o644, 8));
  writeText(b, 108, 8, octal(0, 8));
  writeText(b, 116, 8, octal(0, 8));
  writeText(b, 124, 12, octal(size, 12));
  writeText(b, 136, 12, octal(0, 12));
  writeText(b, 148, 8, '        ');
  b[156] = '0'.charCodeAt(0);
  writeText(b, 257, 6, 'ustar\0');
  writeText(b, 263, 2, '00');
  writeText(b, 345, 155, prefix);
  let sum = 0;
  for (const v of b) sum += v;
  writeText(b, 148, 8, sum.toString(8).padStart(6, '0') + '\0 ');
  return b;
}

/// The tar of the entries, as a Blob (file contents are not copied until read).
export function tarBlob(entries) {
  const parts = [];
  for (const { name, file } of entries) {
    parts.push(header(name, file.size), file);
    const pad = (512 - (file.size % 512)) % 512;
    if (pad) parts.push(new Uint8Array(pad));
  }
  parts.push(new Uint8Array(1024));
  return new Blob(parts, { type: 'application/x-tar' });
}

let crcTable = null;

export function crc32(bytes) {
  if (!crcTable) {
    crcTable = new Uint32Array(256);
    for (let n = 0; n < 256; n++) {
      let c = n;
      for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
      crcTable[n] = c >>> 0;
    }
  }
  let crc = 0xffffffff;
  for (let i = 0; i < bytes.length; i++) crc = crcTable[(crc ^ bytes[i]) & 0xff] ^ (crc >>> 8);
  return (crc ^ 0xffffffff) >>> 0;
}

async function sha256Hex(buffer) {
  if (!(window.crypto && crypto.subtle)) {
    throw new Error('This browser only computes SHA-256 on secure pages (HTTPS or localhost). Open the page over HTTPS, or use "vlma upload" from a terminal.');
  }
  const digest = new Uint8Array(await crypto.subtle.digest('SHA-256', buffer));
  return [...digest].map((v) => v.toString(16).padStart(2, '0')).join('');
}

/// Uploads `blob` (a session tar) as session `name` of `asset`. onProgress({phase, sent,
/// total}) with phase 'hashing' | 'sending' | 'committing'. Resolves to the new Session.
export async function uploadTar({ asset, name, blob, onProgress, signal }) {
  if (blob.size > MAX_BYTES) throw new Error(`This session is ${(blob.size / 1e9).toFixed(1)} GB; the page uploads up to 2 GB. Use "vlma upload" for larger sessions.`);
  onProgress({ phase: 'hashing', sent: 0, total: blob.size });
  const buffer = await blob.arrayBuffer();
  const bytes = new Uint8Array(buffer);
  const sha256 = await sha256Hex(buffer);
  let upload = await post('/v1/uploads', { asset, sessionName: name, totalBytes: String(blob.size), sha256 }, { signal });
  const id = upload.uploadId;
  const step = Math.min(CHUNK_BYTES, Number(upload.maxChunkBytes) || CHUNK_BYTES);
  let offset = Number(upload.receivedBytes || 0);
  let retries = 0;
  while (offset < bytes.length) {
    onProgress({ phase: 'sending', sent: offset, total: bytes.length });
    const piece = bytes.subarray(offset, Math.min(bytes.length, offset + step));
    try {
      const reply = await post(`/v1/uploads/${id}/chunks`, { offset: String(offset), data: encodeBase64(piece), crc32: crc32(piece) }, { signal });
      offset = Number(reply.receivedBytes);
      retries = 0;
    } catch (e) {
      // A dropped connection: ask the server what it has and resume from there.
      if (!(e instanceof ApiError) || e.httpStatus !== 0 || ++retries > 5) throw e;
      await new Promise((r) => setTimeout(r, 1000 * retries));
      upload = await get(`/v1/uploads/${id}`, { signal });
      offset = Number(upload.receivedBytes || 0);
    }
  }
  onProgress({ phase: 'committing', sent: bytes.length, total: bytes.length });
  return post(`/v1/uploads/${id}:commit`, {}, { signal });
}
