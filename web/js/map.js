// A top-down map of an asset on a 2-D canvas: map points from level-of-detail tiles
// (coloured by height with eye-dome shading, or by session), each session's trajectory in
// the asset frame coloured by capture date, a scale bar, the asset frame's axes, pan and
// zoom by mouse, touch and keyboard, and a click to ask about a place.
import { HEIGHT_STOPS, h, rampColor } from './ui.js';
import { TileStore } from './tiles.js';

const BACKGROUND = [22, 27, 34];
const MIN_SCALE = 1e-3, MAX_SCALE = 400;  // css px per metre

export class MapView {
  /// options: {asset, onPlace({x, y}), label}
  constructor(options) {
    this.options = options;
    this.sessions = [];          // [{id, name, color, visible, xyz: Float64Array}]
    this.colorMode = 'height';   // 'height' | 'session'
    this.showPoints = true;
    this.showTrajectories = true;
    this.place = null;           // {x, y, z, radius}
    this.view = null;            // {cx, cy, scale}
    this.store = new TileStore(options.asset, () => this.schedule());
    this.zRange = null;
    this.canvas = h('canvas', {
      class: 'map-canvas', tabindex: 0, role: 'img', id: options.id || 'map',
      'aria-label': options.label || 'Top-down map of the asset. Drag or use the arrow keys to pan, wheel or + and - to zoom, 0 to fit, click or press Enter to ask who saw a place.',
    });
    this.status = h('div', { class: 'map-status', 'aria-live': 'polite' });
    const button = (label, title, fn, id) => h('button', { type: 'button', class: 'map-btn', title, 'aria-label': title, id, onclick: fn }, label);
    this.controls = h('div', { class: 'map-controls' },
      button('+', 'Zoom in', () => this.zoomBy(1.6)),
      button('−', 'Zoom out', () => this.zoomBy(1 / 1.6)),
      button('⤢', 'Fit the asset in the view', () => this.fit(), options.id ? `${options.id}-fit` : 'map-fit'));
    this.element = h('div', { class: 'map' }, this.canvas, this.controls, this.status);
    this.pointers = new Map();
    this.frame = 0;
    this.bindInput();
    this.resizer = new ResizeObserver(() => this.resize());
    this.resizer.observe(this.element);
  }

  destroy() {
    this.resizer.disconnect();
    this.store.destroy();
    cancelAnimationFrame(this.frame);
  }

  async load() {
    await this.store.loadIndex();
    this.updateSessionFilter();
    if (!this.view) this.fit();
    this.schedule();
    return this.store.index;
  }

  setSessions(sessions) {
    this.sessions = sessions;
    this.updateSessionFilter();
    if (!this.view) this.fit();
    this.schedule();
  }

  setVisible(id, visible) {
    const s = this.sessions.find((x) => x.id === id);
    if (s) s.visible = visible;
    this.updateSessionFilter();
    this.schedule();
  }

  updateSessionFilter() {
    if (!this.store.index) return;
    this.store.setSessions(this.sessions.filter((s) => s.visible).map((s) => s.id));
  }

  setColorMode(mode) { this.colorMode = mode; this.schedule(); }
  setShowPoints(v) { this.showPoints = v; this.schedule(); }
  setShowTrajectories(v) { this.showTrajectories = v; this.schedule(); }
  setPlace(place) { this.place = place; this.schedule(); }

  /// Centres the view on (x, y) with `width` metres across.
  focus(x, y, width) {
    const w = this.canvas.clientWidth || 800;
    this.view = { cx: x, cy: y, scale: Math.min(MAX_SCALE, Math.max(MIN_SCALE, w / width)) };
    this.schedule();
  }

  /// The box of the trajectories and map points, with a margin.
  bounds() {
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    for (const s of this.sessions) {
      if (!s.visible || !s.xyz) continue;
      for (let i = 0; i < s.xyz.length; i += 3) {
        x0 = Math.min(x0, s.xyz[i]); x1 = Math.max(x1, s.xyz[i]);
        y0 = Math.min(y0, s.xyz[i + 1]); y1 = Math.max(y1, s.xyz[i + 1]);
      }
    }
    const ix = this.store.index;
    if (ix && ix.levels > 0 && !(x1 > x0)) {
      x0 = ix.minX; x1 = ix.maxX; y0 = ix.minY; y1 = ix.maxY;
    }
    if (!(x1 >= x0)) return null;
    // Room around the paths: the structure the sensors saw reaches well beyond them.
    const pad = Math.max(12, 0.3 * Math.max(x1 - x0, y1 - y0));
    return { x0: x0 - pad, x1: x1 + pad, y0: y0 - pad, y1: y1 + pad };
  }

  fit() {
    const b = this.bounds();
    const w = this.canvas.clientWidth || 800, hgt = this.canvas.clientHeight || 500;
    if (!b) {
      this.view = { cx: 0, cy: 0, scale: 5 };
    } else {
      const scale = Math.min(w / (b.x1 - b.x0), hgt / (b.y1 - b.y0));
      this.view = { cx: (b.x0 + b.x1) / 2, cy: (b.y0 + b.y1) / 2, scale: Math.min(MAX_SCALE, Math.max(MIN_SCALE, scale)) };
    }
    this.schedule();
  }

  zoomBy(factor, sx, sy) {
    if (!this.view) return;
    this.lastInput = performance.now();
    const w = this.canvas.clientWidth, hgt = this.canvas.clientHeight;
    if (sx === undefined) { sx = w / 2; sy = hgt / 2; }
    const before = this.toWorld(sx, sy);
    this.view.scale = Math.min(MAX_SCALE, Math.max(MIN_SCALE, this.view.scale * factor));
    const after = this.toWorld(sx, sy);
    this.view.cx += before.x - after.x;
    this.view.cy += before.y - after.y;
    this.schedule();
  }

  panBy(dxPx, dyPx) {
    this.lastInput = performance.now();
    this.view.cx -= dxPx / this.view.scale;
    this.view.cy += dyPx / this.view.scale;
    this.schedule();
  }

  toWorld(sx, sy) {
    const w = this.canvas.clientWidth, hgt = this.canvas.clientHeight;
    return { x: this.view.cx + (sx - w / 2) / this.view.scale, y: this.view.cy - (sy - hgt / 2) / this.view.scale };
  }

  toScreen(x, y) {
    const w = this.canvas.clientWidth, hgt = this.canvas.clientHeight;
    return { x: w / 2 + (x - this.view.cx) * this.view.scale, y: hgt / 2 - (y - this.view.cy) * this.view.scale };
  }

  /// Highest map point within `r` metres of (x, y) among the loaded tiles, or null.
  heightNear(x, y, r = 1.0) {
    let best = null;
    for (const tile of this.store.tiles.values()) {
      const p = tile.positions;
      for (let i = 0; i < p.length; i += 3) {
        if (Math.abs(p[i] - x) < r && Math.abs(p[i + 1] - y) < r && (best === null || p[i + 2] > best)) best = p[i + 2];
      }
    }
    return best;
  }

  // ---- input

  bindInput() {
    const c = this.canvas;
    c.addEventListener('pointerdown', (e) => {
      c.setPointerCapture(e.pointerId);
      this.pointers.set(e.pointerId, { x: e.offsetX, y: e.offsetY, x0: e.offsetX, y0: e.offsetY });
      this.moved = false;
    });
    c.addEventListener('pointermove', (e) => {
      const p = this.pointers.get(e.pointerId);
      if (!p || !this.view) return;
      if (this.pointers.size === 2) {
        const [a, b] = [...this.pointers.values()];
        const before = Math.hypot(a.x - b.x, a.y - b.y);
        p.x = e.offsetX; p.y = e.offsetY;
        const after = Math.hypot(a.x - b.x, a.y - b.y);
        if (before > 0) this.zoomBy(after / before, (a.x + b.x) / 2, (a.y + b.y) / 2);
        this.moved = true;
        return;
      }
      const dx = e.offsetX - p.x, dy = e.offsetY - p.y;
      p.x = e.offsetX; p.y = e.offsetY;
      if (Math.hypot(p.x - p.x0, p.y - p.y0) > 4) this.moved = true;
      if (this.moved) this.panBy(dx, dy);
    });
    const end = (e) => {
      const p = this.pointers.get(e.pointerId);
      this.pointers.delete(e.pointerId);
      if (p && !this.moved && this.pointers.size === 0 && e.type === 'pointerup' && this.view) {
        const w = this.toWorld(e.offsetX, e.offsetY);
        this.pick(w.x, w.y);
      }
    };
    c.addEventListener('pointerup', end);
    c.addEventListener('pointercancel', end);
    c.addEventListener('wheel', (e) => {
      e.preventDefault();
      this.zoomBy(Math.exp(-e.deltaY * (e.deltaMode === 1 ? 0.05 : 0.0015)), e.offsetX, e.offsetY);
    }, { passive: false });
    c.addEventListener('dblclick', (e) => this.zoomBy(2, e.offsetX, e.offsetY));
    c.addEventListener('keydown', (e) => {
      if (!this.view) return;
      const step = 0.15 * Math.min(c.clientWidth, c.clientHeight);
      const keys = {
        ArrowLeft: () => this.panBy(step, 0), ArrowRight: () => this.panBy(-step, 0),
        ArrowUp: () => this.panBy(0, step), ArrowDown: () => this.panBy(0, -step),
        '+': () => this.zoomBy(1.6), '=': () => this.zoomBy(1.6), '-': () => this.zoomBy(1 / 1.6),
        '0': () => this.fit(),
        Enter: () => this.pick(this.view.cx, this.view.cy), ' ': () => this.pick(this.view.cx, this.view.cy),
      };
      if (keys[e.key]) {
        e.preventDefault();
        this.keyboard = true;
        keys[e.key]();
      }
    });
    c.addEventListener('focus', () => this.schedule());
    c.addEventListener('blur', () => { this.keyboard = false; this.schedule(); });
  }

  pick(x, y) {
    if (this.options.onPlace) this.options.onPlace({ x, y });
  }

  // ---- drawing

  resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr)), hgt = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
    if (this.canvas.width !== w || this.canvas.height !== hgt) {
      this.canvas.width = w;
      this.canvas.height = hgt;
      if (!this.view && this.canvas.clientWidth > 0) this.fit();
      this.schedule();
    }
  }

  schedule() {
    if (this.frame) return;
    this.frame = requestAnimationFrame(() => {
      this.frame = 0;
      this.draw();
    });
  }

  draw() {
    const c = this.canvas, ctx = c.getContext('2d');
    if (!this.view || c.width < 2) return;
    const t0 = performance.now();
    const dpr = c.width / Math.max(1, c.clientWidth);
    const W = c.width, H = c.height;
    let drawn = 0, level = -1, waiting = false;
    if (this.moving()) {
      // While the view moves, the last point image is shifted and scaled (cheap at any
      // point count); the points are drawn afresh once the input pauses.
      this.blitLayer(ctx, W, H, dpr);
      drawn = this.layer ? this.layer.drawn : 0;
      waiting = true;
      clearTimeout(this.settle);
      this.settle = setTimeout(() => this.schedule(), 140);
    } else {
      const image = ctx.createImageData(W, H);
      const pixels = new Uint32Array(image.data.buffer);
      pixels.fill(packColor(BACKGROUND));
      ({ drawn, level, waiting } = this.drawPoints(pixels, W, H, dpr));
      ctx.putImageData(image, 0, 0);
      this.keepLayer(image, drawn);
    }
    ctx.save();
      const corner0 = this.toWorld(0, c.clientHeight), corner1 = this.toWorld(c.clientWidth, 0);
      const box = { x0: corner0.x, y0: corner0.y, x1: corner1.x, y1: corner1.y };
      const plan = this.store.plan(box, this.view.scale * dpr);
      level = plan.level;
      this.store.request(plan.tiles);
      waiting = this.store.pending(plan.tiles);
      const draw = new Set();
      for (const t of plan.tiles) {
        const tile = this.store.bestAvailable(t);
        if (tile) draw.add(tile);
      }
    ctx.scale(dpr, dpr);
    const trajectories = this.showTrajectories ? this.drawTrajectories(ctx) : 0;
    this.drawPlace(ctx);
    this.drawScale(ctx);
    this.drawAxes(ctx);
    if (this.keyboard && document.activeElement === c) this.drawCrosshair(ctx);
    ctx.restore();
    const d = c.dataset;
    d.pointsDrawn = String(drawn);
    d.trajectoriesDrawn = String(trajectories);
    d.level = String(level);
    d.view = `${this.view.cx.toFixed(3)},${this.view.cy.toFixed(3)},${this.view.scale.toFixed(5)}`;
    d.ready = String(!waiting);
    d.drawMs = (performance.now() - t0).toFixed(1);
    const err = this.store.lastError;
    this.status.textContent = err ? `Some map tiles could not be loaded: ${err.message}` :
      (this.showPoints && !this.store.empty ? `${formatCount(drawn)} points${waiting ? ' · loading…' : ''}` : '');
  }

  /// Plans, requests and rasterises the tiles of the current view into `pixels`.
  drawPoints(pixels, W, H, dpr) {
    if (!this.showPoints || this.store.empty) return { drawn: 0, level: -1, waiting: false };
    const c = this.canvas;
    const corner0 = this.toWorld(0, c.clientHeight), corner1 = this.toWorld(c.clientWidth, 0);
    const box = { x0: corner0.x, y0: corner0.y, x1: corner1.x, y1: corner1.y };
    const plan = this.store.plan(box, this.view.scale * dpr);
    this.store.request(plan.tiles);
    const draw = new Set();
    for (const t of plan.tiles) {
      const tile = this.store.bestAvailable(t);
      if (tile) draw.add(tile);
    }
    const drawn = this.rasterise([...draw].sort((a, b) => a.level - b.level), pixels, W, H, dpr);
    return { drawn, level: plan.level, waiting: this.store.pending(plan.tiles) };
  }

  moving() {
    return this.layer && performance.now() - (this.lastInput || 0) < 120;
  }

  keepLayer(image, drawn) {
    if (!this.layer || this.layer.canvas.width !== image.width || this.layer.canvas.height !== image.height) {
      const canvas = document.createElement('canvas');
      canvas.width = image.width;
      canvas.height = image.height;
      this.layer = { canvas };
    }
    this.layer.canvas.getContext('2d').putImageData(image, 0, 0);
    Object.assign(this.layer, { cx: this.view.cx, cy: this.view.cy, scale: this.view.scale, drawn });
  }

  /// The kept point image moved to the current view: screen' = (screen - centre) * r +
  /// centre + (layer centre - view centre) * scale, in device pixels.
  blitLayer(ctx, W, H, dpr) {
    const L = this.layer, r = this.view.scale / L.scale;
    ctx.fillStyle = `rgb(${BACKGROUND.join(',')})`;
    ctx.fillRect(0, 0, W, H);
    const ox = W / 2 - (W / 2) * r + (L.cx - this.view.cx) * this.view.scale * dpr;
    const oy = H / 2 - (H / 2) * r - (L.cy - this.view.cy) * this.view.scale * dpr;
    ctx.imageSmoothingEnabled = r < 1;
    ctx.drawImage(L.canvas, ox, oy, W * r, H * r);
  }

  heightColorTable() {
    if (!this.zRange) {
      const level0 = this.store.tiles.get('0/0/0');
      if (level0 && level0.count) {
        const zs = [];
        for (let i = 2; i < level0.positions.length; i += 3 * Math.max(1, Math.floor(level0.count / 5000))) zs.push(level0.positions[i]);
        zs.sort((a, b) => a - b);
        this.zRange = [zs[Math.floor(zs.length * 0.02)], zs[Math.floor(zs.length * 0.98)]];
      }
    }
    const ix = this.store.index;
    const [z0, z1] = this.zRange || [ix.minZ, ix.maxZ];
    const lut = new Uint32Array(256);
    for (let i = 0; i < 256; i++) lut[i] = packColor(rampColor(i / 255, HEIGHT_STOPS));
    return { lut, z0, span: Math.max(0.1, z1 - z0) };
  }

  /// Points into the pixel buffer, highest point per pixel wins (a z-buffer), then eye-dome
  /// shading from the z-buffer so shapes read without a 3-D view.
  rasterise(tiles, pixels, W, H, dpr) {
    const k = this.view.scale * dpr, cx = this.view.cx, cy = this.view.cy, hw = W / 2, hh = H / 2;
    const zbuf = new Float32Array(W * H).fill(-Infinity);
    const { lut, z0, span } = this.heightColorTable();
    const colors = new Map(this.sessions.map((s) => [s.id, packColor(s.color)]));
    let drawn = 0;
    for (const tile of tiles) {
      this.store.touch(tile);
      const p = tile.positions, idx = tile.session;
      const sessionColor = tile.sessionIds.map((id) => colors.get(id) || packColor([200, 200, 200]));
      const size = Math.max(1, Math.min(8, Math.ceil(tile.voxel * k * 1.15)));
      const half = size >> 1;
      for (let i = 0, n = tile.count; i < n; i++) {
        const X = p[3 * i], Y = p[3 * i + 1], Z = p[3 * i + 2];
        const sx = Math.floor(hw + (X - cx) * k) - half, sy = Math.floor(hh - (Y - cy) * k) - half;
        if (sx < -size || sy < -size || sx >= W || sy >= H) continue;
        const color = this.colorMode === 'session' ? sessionColor[idx[i]] : lut[Math.max(0, Math.min(255, ((Z - z0) / span * 255) | 0))];
        drawn++;
        for (let yy = Math.max(0, sy); yy < Math.min(H, sy + size); yy++) {
          for (let xx = Math.max(0, sx), o = yy * W + xx; xx < Math.min(W, sx + size); xx++, o++) {
            if (Z > zbuf[o]) { zbuf[o] = Z; pixels[o] = color; }
          }
        }
      }
    }
    if (drawn) shade(pixels, zbuf, W, H, k);
    return drawn;
  }

  drawTrajectories(ctx) {
    let count = 0;
    const w = this.canvas.clientWidth, hgt = this.canvas.clientHeight;
    for (const s of this.sessions) {
      if (!s.visible || !s.xyz || s.xyz.length < 3) continue;
      ctx.beginPath();
      let onScreen = false;
      for (let i = 0; i < s.xyz.length; i += 3) {
        const p = this.toScreen(s.xyz[i], s.xyz[i + 1]);
        if (i === 0) ctx.moveTo(p.x, p.y); else ctx.lineTo(p.x, p.y);
        if (p.x >= 0 && p.y >= 0 && p.x <= w && p.y <= hgt) onScreen = true;
      }
      ctx.lineJoin = 'round';
      ctx.lineCap = 'round';
      ctx.strokeStyle = 'rgba(0, 0, 0, 0.75)';
      ctx.lineWidth = 5;
      ctx.stroke();
      ctx.strokeStyle = `rgb(${s.color.join(',')})`;
      ctx.lineWidth = 2.5;
      ctx.stroke();
      const start = this.toScreen(s.xyz[0], s.xyz[1]);
      ctx.fillStyle = `rgb(${s.color.join(',')})`;
      ctx.strokeStyle = '#000';
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.arc(start.x, start.y, 4.5, 0, 2 * Math.PI);
      ctx.fill();
      ctx.stroke();
      const n = s.xyz.length / 3;
      if (n >= 2) arrowHead(ctx, this.toScreen(s.xyz[3 * (n - 2)], s.xyz[3 * (n - 2) + 1]), this.toScreen(s.xyz[3 * (n - 1)], s.xyz[3 * (n - 1) + 1]), s.color);
      if (onScreen) count++;
    }
    return count;
  }

  drawPlace(ctx) {
    if (!this.place) return;
    const p = this.toScreen(this.place.x, this.place.y);
    const r = Math.max(6, (this.place.radius || 0) * this.view.scale);
    ctx.strokeStyle = '#fff';
    ctx.fillStyle = 'rgba(255, 255, 255, 0.12)';
    ctx.lineWidth = 2;
    ctx.setLineDash([5, 4]);
    ctx.beginPath();
    ctx.arc(p.x, p.y, r, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.beginPath();
    ctx.moveTo(p.x - 8, p.y); ctx.lineTo(p.x + 8, p.y);
    ctx.moveTo(p.x, p.y - 8); ctx.lineTo(p.x, p.y + 8);
    ctx.stroke();
  }

  drawCrosshair(ctx) {
    const x = this.canvas.clientWidth / 2, y = this.canvas.clientHeight / 2;
    ctx.strokeStyle = '#ffd166';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x - 14, y); ctx.lineTo(x - 4, y); ctx.moveTo(x + 4, y); ctx.lineTo(x + 14, y);
    ctx.moveTo(x, y - 14); ctx.lineTo(x, y - 4); ctx.moveTo(x, y + 4); ctx.lineTo(x, y + 14);
    ctx.stroke();
  }

  drawScale(ctx) {
    const target = 110 / this.view.scale;  // metres in ~110 px
    const p = 10 ** Math.floor(Math.log10(target));
    const metres = [1, 2, 5, 10].map((m) => m * p).filter((m) => m <= target).pop() || p;
    const px = metres * this.view.scale;
    const x = 14, y = this.canvas.clientHeight - 18;
    ctx.fillStyle = 'rgba(0, 0, 0, 0.55)';
    ctx.fillRect(x - 6, y - 22, px + 12, 32);
    ctx.strokeStyle = '#fff';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x, y - 5); ctx.lineTo(x, y); ctx.lineTo(x + px, y); ctx.lineTo(x + px, y - 5);
    ctx.stroke();
    ctx.fillStyle = '#fff';
    ctx.font = '12px system-ui, sans-serif';
    ctx.textBaseline = 'bottom';
    ctx.fillText(metres >= 1000 ? `${metres / 1000} km` : metres >= 1 ? `${metres} m` : `${Math.round(metres * 100)} cm`, x, y - 7);
  }

  drawAxes(ctx) {
    const x = this.canvas.clientWidth - 62, y = this.canvas.clientHeight - 26;
    ctx.fillStyle = 'rgba(0, 0, 0, 0.55)';
    ctx.fillRect(x - 14, y - 46, 66, 62);
    ctx.lineWidth = 2;
    const arrow = (dx, dy, color, label) => {
      ctx.strokeStyle = color;
      ctx.fillStyle = color;
      ctx.beginPath();
      ctx.moveTo(x, y);
      ctx.lineTo(x + dx, y + dy);
      ctx.stroke();
      arrowHead(ctx, { x, y }, { x: x + dx, y: y + dy }, null, color);
      ctx.font = 'bold 12px system-ui, sans-serif';
      ctx.textBaseline = 'middle';
      ctx.fillText(label, x + dx + (dx ? 5 : -4), y + dy + (dy ? -7 : 0));
    };
    arrow(28, 0, '#ff8a80', 'x');
    arrow(0, -28, '#b9f6ca', 'y');
    ctx.fillStyle = '#ddd';
    ctx.font = '10px system-ui, sans-serif';
    ctx.textBaseline = 'top';
    ctx.fillText('asset frame', x - 12, y + 4);
  }
}

function packColor(rgb) {
  return (255 << 24 | rgb[2] << 16 | rgb[1] << 8 | rgb[0]) >>> 0;  // RGBA bytes, little-endian
}

/// Eye-dome lighting on the z-buffer: darkens pixels lower than their neighbours.
function shade(pixels, zbuf, W, H, pxPerM) {
  const strength = 1.4 * Math.min(1, 8 / Math.max(1, pxPerM));  // per metre of step, per pixel of view
  const out = new Uint32Array(pixels);
  for (let y = 1; y < H - 1; y++) {
    for (let x = 1, o = y * W + 1; x < W - 1; x++, o++) {
      const z = zbuf[o];
      if (z === -Infinity) continue;
      const s = step(zbuf[o - 1], z) + step(zbuf[o + 1], z) + step(zbuf[o - W], z) + step(zbuf[o + W], z);
      const f = Math.exp(-strength * s * 3);
      if (f > 0.98) continue;
      const c = pixels[o];
      out[o] = (255 << 24 | ((c >> 16 & 255) * f) << 16 | ((c >> 8 & 255) * f) << 8 | (c & 255) * f) >>> 0;
    }
  }
  pixels.set(out);
}

function step(zn, z) {
  return zn > z ? zn - z : 0;  // an empty neighbour (-Infinity) adds nothing
}

function arrowHead(ctx, from, to, rgb, color) {
  const a = Math.atan2(to.y - from.y, to.x - from.x);
  if (!isFinite(a)) return;
  ctx.fillStyle = color || `rgb(${rgb.join(',')})`;
  ctx.strokeStyle = '#000';
  ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(to.x + 7 * Math.cos(a), to.y + 7 * Math.sin(a));
  ctx.lineTo(to.x + 6 * Math.cos(a + 2.5), to.y + 6 * Math.sin(a + 2.5));
  ctx.lineTo(to.x + 6 * Math.cos(a - 2.5), to.y + 6 * Math.sin(a - 2.5));
  ctx.closePath();
  ctx.fill();
  if (!color) ctx.stroke();
}

function formatCount(n) {
  return n >= 1e6 ? `${(n / 1e6).toFixed(2)} M` : n >= 1e3 ? `${(n / 1e3).toFixed(0)} k` : String(n);
}
