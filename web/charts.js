// The page's charts, canvas 2D, no library: the search pass's firing rate per layer (bars, the
// layers in execution order), the last WINDOW frames' energy (SNN and its ANN, mJ) and fps (lines),
// and the fusion model's motion map and mask. `push` takes one tracked frame; the drawing happens at
// most once per animation frame, however fast the worker answers.
export const WINDOW = 120;

const INK = '#222', MUTED = '#777', GRID = '#e3e3e3';
const SNN = '#d9480f', ANN = '#5c6bc0', FPS = '#2b8a3e';
// one colour per part of the network (the first part of a layer's name: backbone, neck, head)
const PARTS = ['#1c7ed6', '#e8590c', '#2f9e44', '#ae3ec9', '#f08c00', '#0c8599'];
const FONT = '11px system-ui, sans-serif';

const finite = (v) => typeof v === 'number' && Number.isFinite(v);
// a round ceiling for an axis (1, 2, 2.5 or 5 times a power of ten), so the scale moves in steps
function niceCeil(v) {
  if (!(v > 0)) return 1;
  const p = 10 ** Math.floor(Math.log10(v));
  return [1, 2, 2.5, 5, 10].map((m) => m * p).find((c) => c >= v * 0.999);
}
const fmt = (v) => (v >= 100 ? v.toFixed(0) : v >= 10 ? v.toFixed(1) : v >= 1 ? v.toFixed(2) : v.toPrecision(2));

export class Charts {
  // canvases: {rates, energy, fps, motion, mask}
  constructor(canvases) {
    this.c = canvases;
    this.sites = [];
    this.rates = [];
    this.series = { snn: [], ann: [], fps: [] };
    this.maps = { motion: null, mask: null };
    this.dirty = new Set(['rates', 'energy', 'fps']);
    this.pending = false;
    this.draws = 0; // animation frames that drew (for tests)
    canvases.rates.addEventListener('mousemove', (e) => this.hover(e));
    this.schedule();
  }

  // One tracked frame: {energy_j, ann_energy_j, fps, sites, rates, motion: {cols, rows, px}, mask: {size, px}}.
  // A missing or non-finite value is skipped (a gap in its line), never thrown.
  push(f) {
    const mj = (j) => (finite(j) && j >= 0 ? j * 1e3 : NaN);
    this.add('snn', mj(f.energy_j));
    this.add('ann', mj(f.ann_energy_j));
    this.add('fps', finite(f.fps) && f.fps >= 0 ? f.fps : NaN);
    this.dirty.add('energy').add('fps');
    if (f.rates && f.sites && f.rates.length === f.sites.length) {
      this.sites = f.sites;
      this.rates = Array.from(f.rates, (r) => (finite(r) && r >= 0 ? r : NaN));
      this.dirty.add('rates');
    }
    if (f.motion) { this.maps.motion = f.motion; this.dirty.add('motion'); }
    if (f.mask) { this.maps.mask = f.mask; this.dirty.add('mask'); }
    this.schedule();
  }

  // A new model: its layers and views are another model's.
  clear() {
    this.sites = [];
    this.rates = [];
    this.maps = { motion: null, mask: null };
    this.dirty.add('rates');
    this.schedule();
  }

  add(k, v) {
    const s = this.series[k];
    s.push(v);
    if (s.length > WINDOW) s.shift();
  }

  schedule() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      if (!this.dirty.size) return;
      for (const k of this.dirty) this[`draw_${k}`]();
      this.dirty.clear();
      this.draws += 1;
    });
  }

  // ------------------------------------------------------------ firing rates
  draw_rates() {
    const cv = this.c.rates, g = cv.getContext('2d');
    const W = cv.width, H = cv.height, L = 30, R = 4, T = 16, B = 16;
    g.clearRect(0, 0, W, H);
    g.font = FONT;
    g.textBaseline = 'alphabetic';
    const n = this.rates.length;
    if (!n) {
      g.fillStyle = MUTED;
      g.fillText('firing rates: on tracked SNN frames (an ANN has no spikes)', 4, H / 2);
      return;
    }
    const ok = this.rates.filter(finite);
    const max = niceCeil(Math.max(1, ...ok));
    const y = (v) => T + (H - T - B) * (1 - v / max);
    // grid: 0, 1 (one spike per neuron and step) and the top
    g.strokeStyle = GRID;
    g.fillStyle = MUTED;
    g.textAlign = 'right';
    for (const v of [0, 1, max].filter((v, i, a) => a.indexOf(v) === i)) {
      g.beginPath(); g.moveTo(L, y(v) + 0.5); g.lineTo(W - R, y(v) + 0.5); g.stroke();
      g.fillText(fmt(v), L - 3, y(v) + 4);
    }
    const bw = (W - L - R) / n;
    const parts = [];
    for (let i = 0; i < n; i++) {
      const part = String(this.sites[i]).split('.')[0];
      if (!parts.length || parts[parts.length - 1].name !== part) parts.push({ name: part, from: i, to: i });
      parts[parts.length - 1].to = i;
      const v = this.rates[i];
      if (!finite(v)) continue;
      g.fillStyle = PARTS[(parts.length - 1) % PARTS.length];
      const top = y(v);
      g.fillRect(L + i * bw + (bw > 3 ? 0.5 : 0), top, Math.max(1, bw - (bw > 3 ? 1 : 0)), y(0) - top);
    }
    // each part's name under its bars
    g.textAlign = 'center';
    for (const p of parts) {
      const x0 = L + p.from * bw, x1 = L + (p.to + 1) * bw;
      g.fillStyle = PARTS[parts.indexOf(p) % PARTS.length];
      g.fillRect(x0, H - B + 2, x1 - x0 - 1, 2);
      g.fillStyle = INK;
      g.fillText(p.name, (x0 + x1) / 2, H - 2, x1 - x0);
    }
    const mean = ok.reduce((a, b) => a + b, 0) / Math.max(1, ok.length);
    g.textAlign = 'left';
    g.fillStyle = INK;
    g.fillText(`spikes / neuron / step, ${n} layers in order (mean ${mean.toFixed(3)})`, L, 11);
  }

  // the layer under the pointer, as the canvas's tooltip
  hover(e) {
    const cv = this.c.rates, n = this.rates.length;
    if (!n) return;
    const r = cv.getBoundingClientRect();
    const x = (e.clientX - r.left) * (cv.width / r.width);
    const i = Math.floor((x - 30) / ((cv.width - 34) / n));
    cv.title = i >= 0 && i < n ? `${this.sites[i]}: ${finite(this.rates[i]) ? this.rates[i].toFixed(3) : '-'}` : '';
  }

  // ------------------------------------------------------------ lines over the last WINDOW frames
  lines(cv, lines, unit) {
    const g = cv.getContext('2d');
    const W = cv.width, H = cv.height, L = 38, R = 4, T = 16, B = 4;
    g.clearRect(0, 0, W, H);
    g.font = FONT;
    const all = lines.flatMap((l) => l.v.filter(finite));
    const max = niceCeil(all.length ? Math.max(...all) : 1);
    const y = (v) => T + (H - T - B) * (1 - v / max);
    const x = (i) => L + (W - L - R) * (i / (WINDOW - 1));
    g.strokeStyle = GRID;
    g.fillStyle = MUTED;
    g.textAlign = 'right';
    for (const v of [0, max / 2, max]) {
      g.beginPath(); g.moveTo(L, Math.round(y(v)) + 0.5); g.lineTo(W - R, Math.round(y(v)) + 0.5); g.stroke();
      g.fillText(fmt(v), L - 3, y(v) + 4);
    }
    g.lineWidth = 1.5;
    g.textAlign = 'left';
    let lx = L;
    for (const l of lines) {
      // the newest frame at the right edge
      const off = WINDOW - l.v.length;
      g.strokeStyle = l.colour;
      g.beginPath();
      let pen = false;
      l.v.forEach((v, i) => {
        if (!finite(v)) { pen = false; return; }
        if (pen) g.lineTo(x(off + i), y(v)); else g.moveTo(x(off + i), y(v));
        pen = true;
      });
      g.stroke();
      const last = [...l.v].reverse().find(finite);
      const label = `${l.name} ${last === undefined ? '-' : fmt(last)}${unit}`;
      g.fillStyle = l.colour;
      g.fillText(label, lx, 11);
      lx += g.measureText(label).width + 14;
    }
    g.lineWidth = 1;
    g.fillStyle = MUTED;
    g.textAlign = 'right';
    const span = `last ${WINDOW} frames`;
    if (lx + g.measureText(span).width < W - R) g.fillText(span, W - R, 11); // where the legend leaves room
  }

  draw_energy() {
    this.lines(this.c.energy, [{ name: 'SNN', colour: SNN, v: this.series.snn },
                               { name: 'ANN', colour: ANN, v: this.series.ann }], ' mJ');
  }

  draw_fps() {
    this.lines(this.c.fps, [{ name: 'fps', colour: FPS, v: this.series.fps }], '');
  }

  // ------------------------------------------------------------ fusion views
  draw_motion() {
    const m = this.maps.motion; // u8 per cell: 255 ON (white), 128 OFF only (red), 0 none
    if (m) map(this.c.motion, m.px, m.cols, m.rows, (v) => (v >= 255 ? [255, 255, 255] : v > 0 ? [230, 40, 40] : [0, 0, 0]));
  }

  // The mask scales the RGB input: above 1 (amplified) orange, below 1 (damped) blue, 1 black; the
  // colour is stretched to the frame's largest |mask - 1|, written in the corner, since a trained
  // mask stays within a few thousandths of 1.
  draw_mask() {
    const m = this.maps.mask;
    if (!m || !m.values) return;
    let dev = 0, lo = Infinity, hi = -Infinity;
    for (const v of m.values) if (finite(v)) { dev = Math.max(dev, Math.abs(v - 1)); lo = Math.min(lo, v); hi = Math.max(hi, v); }
    const s = dev > 1e-9 ? 1 / dev : 0;
    map(this.c.mask, m.values, m.size, m.size, (v) => {
      if (!finite(v)) return [0, 0, 0];
      const d = (v - 1) * s;
      return d >= 0 ? [255 * d, 150 * d, 0] : [40 * -d, 120 * -d, 255 * -d];
    });
    const g = this.c.mask.getContext('2d');
    g.font = '10px system-ui, sans-serif';
    g.fillStyle = '#ddd';
    g.textAlign = 'left';
    if (lo <= hi) g.fillText(s ? `${lo.toFixed(4)} .. ${hi.toFixed(4)}` : `${lo.toFixed(4)} everywhere`, 3, this.c.mask.height - 4);
  }
}

const scratch = document.createElement('canvas');
function map(canvas, px, w, h, colour) {
  if (!(w > 0 && h > 0) || !px || px.length !== w * h) return; // a bad view is skipped
  const img = new ImageData(w, h);
  for (let i = 0; i < px.length; i++) {
    const [r, g, b] = colour(px[i]);
    img.data[4 * i] = r;
    img.data[4 * i + 1] = g;
    img.data[4 * i + 2] = b;
    img.data[4 * i + 3] = 255;
  }
  scratch.width = w;
  scratch.height = h;
  scratch.getContext('2d').putImageData(img, 0, 0);
  const c = canvas.getContext('2d');
  c.imageSmoothingEnabled = false;
  c.drawImage(scratch, 0, 0, canvas.width, canvas.height);
}
