// The asset map's level-of-detail tiles (GetAssetMap / GetMapTile): which tiles a view
// needs under a point budget, fetching them a few at a time, keeping them in a bounded cache.
import { ApiError, decodeBase64, get, query } from './api.js';

const MAX_FETCHES = 2;               // tile requests in flight
const CACHE_POINTS = 6_000_000;      // points kept in memory across levels
export const POINT_BUDGET = 1_000_000;  // points drawn at once (Potree's default budget)

export class TileStore {
  constructor(asset, onChange) {
    this.asset = asset;
    this.onChange = onChange;  // called when a tile arrives or the index changes
    this.index = null;
    this.sessionIds = null;    // null = all sessions on the map
    this.tiles = new Map();    // key -> tile
    this.inflight = new Map(); // key -> AbortController
    this.failed = new Set();
    this.lastError = null;
    this.cachedPoints = 0;
    this.controller = new AbortController();
  }

  destroy() {
    this.controller.abort();
    for (const c of this.inflight.values()) c.abort();
  }

  async loadIndex() {
    this.index = await get(`/v1/assets/${encodeURIComponent(this.asset)}/map`, { signal: this.controller.signal });
    this.reset();
    return this.index;
  }

  /// Restricts the points to these sessions (ids as strings); clears the cache.
  setSessions(ids) {
    const all = (this.index && this.index.sessions || []).map((s) => String(s.sessionId));
    const chosen = ids.filter((id) => all.includes(id)).sort();
    const next = chosen.length === all.length ? null : chosen;
    if (JSON.stringify(next) === JSON.stringify(this.sessionIds)) return;
    this.sessionIds = next;
    this.reset();
  }

  reset() {
    for (const c of this.inflight.values()) c.abort();
    this.inflight.clear();
    this.tiles.clear();
    this.failed.clear();
    this.cachedPoints = 0;
  }

  get empty() {
    return !this.index || !this.index.levels || (this.sessionIds && this.sessionIds.length === 0);
  }

  tileSize(level) {
    return this.index.rootSizeM / 2 ** level;
  }

  voxel(level) {
    return this.tileSize(level) / this.index.tileGrid;
  }

  /// False when a loaded ancestor says the tile has no points.
  mayExist(level, x, y) {
    for (let l = level - 1, cx = x, cy = y; l >= 0; l--) {
      const px = cx >> 1, py = cy >> 1;
      const parent = this.tiles.get(`${l}/${px}/${py}`);
      if (parent) return (parent.children & (1 << ((cy & 1) * 2 + (cx & 1)))) !== 0;
      cx = px;
      cy = py;
    }
    return true;
  }

  /// Tiles of `level` meeting the view box [x0, x1] x [y0, y1] (metres), nearest the centre first.
  visible(level, box) {
    const s = this.tileSize(level), n = 2 ** level, ix = this.index;
    const clamp = (v) => Math.max(0, Math.min(n - 1, v));
    const tx0 = clamp(Math.floor((box.x0 - ix.originX) / s)), tx1 = clamp(Math.floor((box.x1 - ix.originX) / s));
    const ty0 = clamp(Math.floor((box.y0 - ix.originY) / s)), ty1 = clamp(Math.floor((box.y1 - ix.originY) / s));
    if (box.x1 < ix.originX || box.y1 < ix.originY || box.x0 > ix.originX + ix.rootSizeM || box.y0 > ix.originY + ix.rootSizeM) return [];
    const cx = (box.x0 + box.x1) / 2, cy = (box.y0 + box.y1) / 2;
    const out = [];
    for (let ty = ty0; ty <= ty1; ty++) {
      for (let tx = tx0; tx <= tx1; tx++) {
        if (!this.mayExist(level, tx, ty)) continue;
        const mx = ix.originX + (tx + 0.5) * s, my = ix.originY + (ty + 0.5) * s;
        out.push({ level, x: tx, y: ty, key: `${level}/${tx}/${ty}`, d: (mx - cx) ** 2 + (my - cy) ** 2 });
      }
    }
    out.sort((a, b) => a.d - b.d);
    return out;
  }

  /// Estimated points of a tile: its count when loaded, else a share of its parent's.
  estimate(t) {
    const tile = this.tiles.get(t.key);
    if (tile) return tile.count;
    const parent = this.tiles.get(`${t.level - 1}/${t.x >> 1}/${t.y >> 1}`);
    if (parent) return parent.count;  // a child holds up to ~4x its share of the parent's voxels
    return (this.index.tileGrid ** 2) / 2;
  }

  /// The level and tiles for a view: the finest level whose voxel is at most `maxVoxelPx`
  /// device pixels, made coarser while the estimate exceeds the point budget.
  plan(box, pxPerM, maxVoxelPx = 1.5) {
    if (this.empty) return { level: -1, tiles: [] };
    const levels = this.index.levels;
    let level = levels - 1;
    for (let l = 0; l < levels; l++) {
      if (this.voxel(l) * pxPerM <= maxVoxelPx) { level = l; break; }
    }
    let tiles = this.visible(level, box);
    while (level > 0 && tiles.reduce((sum, t) => sum + this.estimate(t), 0) > POINT_BUDGET) {
      level--;
      tiles = this.visible(level, box);
    }
    return { level, tiles };
  }

  /// A loaded tile or its nearest loaded ancestor.
  bestAvailable(t) {
    for (let l = t.level, x = t.x, y = t.y; l >= 0; l--, x >>= 1, y >>= 1) {
      const tile = this.tiles.get(`${l}/${x}/${y}`);
      if (tile) return tile;
    }
    return null;
  }

  /// Starts fetches for the wanted tiles (in order) while fewer than MAX_FETCHES run, and
  /// for their ancestors first (so something shows at once).
  request(wanted) {
    const queue = [];
    for (const t of wanted) {
      for (let l = 0; l < t.level; l++) {
        const k = `${l}/${t.x >> (t.level - l)}/${t.y >> (t.level - l)}`;
        if (!this.tiles.has(k) && !queue.some((q) => q.key === k)) queue.push({ level: l, x: t.x >> (t.level - l), y: t.y >> (t.level - l), key: k });
      }
      queue.push(t);
    }
    for (const t of queue) {
      if (this.inflight.size >= MAX_FETCHES) break;
      if (this.tiles.has(t.key) || this.inflight.has(t.key) || this.failed.has(t.key)) continue;
      this.fetch(t);
    }
  }

  pending(wanted) {
    return wanted.some((t) => !this.tiles.has(t.key) && !this.failed.has(t.key));
  }

  async fetch(t) {
    const controller = new AbortController();
    this.inflight.set(t.key, controller);
    const sessions = this.sessionIds;
    const path = `/v1/assets/${encodeURIComponent(this.asset)}/map/tiles/${t.level}/${t.x}/${t.y}` +
      query({ version: this.index.version, sessionIds: sessions || [] });
    try {
      const reply = await get(path, { signal: controller.signal });
      if (sessions !== this.sessionIds) return;  // the filter changed meanwhile
      const bytes = decodeBase64(reply.positions);
      const index = decodeBase64(reply.sessionIndex);
      const tile = {
        key: t.key, level: t.level, x: t.x, y: t.y,
        count: reply.pointCount || 0,
        voxel: reply.voxelM,
        children: reply.children || 0,
        positions: new Float32Array(bytes.buffer, bytes.byteOffset, bytes.byteLength / 4),
        session: new Uint16Array(index.buffer, index.byteOffset, index.byteLength / 2),
        sessionIds: (reply.sessionIds || []).map(String),
        used: performance.now(),
      };
      this.tiles.set(t.key, tile);
      this.cachedPoints += tile.count;
      this.evict();
      this.lastError = null;
    } catch (e) {
      if (e.name === 'AbortError') return;
      if (e instanceof ApiError && e.httpStatus === 409) {
        // The map changed (a session was aligned meanwhile): start over with the new index.
        try { await this.loadIndex(); } catch (_) { /* reported below */ }
      } else {
        this.failed.add(t.key);
        this.lastError = e;
      }
    } finally {
      if (this.inflight.get(t.key) === controller) this.inflight.delete(t.key);
      this.onChange();
    }
  }

  touch(tile) {
    tile.used = performance.now();
  }

  evict() {
    if (this.cachedPoints <= CACHE_POINTS) return;
    const byAge = [...this.tiles.values()].filter((t) => t.level > 0).sort((a, b) => a.used - b.used);
    for (const t of byAge) {
      if (this.cachedPoints <= CACHE_POINTS * 0.8) break;
      this.tiles.delete(t.key);
      this.cachedPoints -= t.count;
    }
  }
}
