// Small canvas plots drawn by hand (no plotting library): line plots with axes, units, legend and
// optional equal aspect; a rolling time plot fed sample by sample; box plots.

const AXIS = "#8a96a8";
const GRID = "rgba(138,150,168,0.16)";
const TEXT = "#c8d1dc";
const FONT = "11px ui-monospace, SFMono-Regular, Menlo, Consolas, monospace";
export const COLORS = ["#4fc3f7", "#ffb74d", "#81c784", "#e57373", "#ba68c8", "#fff176", "#4db6ac"];

export function niceTicks(lo, hi, count = 5) {
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [];
  if (hi <= lo) return [lo];
  const raw = (hi - lo) / count;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) {
    out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  }
  return out;
}

function fmt(v) {
  const a = Math.abs(v);
  if (a === 0) return "0";
  if (a >= 1e5 || a < 0.01) return v.toExponential(1);
  if (a >= 1000) return v.toFixed(0);
  if (a >= 100) return v.toFixed(0);
  if (a >= 10) return v.toFixed(1).replace(/\.0$/, "");
  return v.toFixed(2).replace(/0+$/, "").replace(/\.$/, "");
}

// Fit the canvas backing store to its CSS size and device pixel ratio; returns the 2D context.
export function fitCanvas(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(10, canvas.clientWidth);
  const h = Math.max(10, canvas.clientHeight);
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { ctx, w, h };
}

function extent(series, key) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const s of series) {
    for (const v of s[key]) {
      if (Number.isFinite(v)) {
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
  }
  return [lo, hi];
}

function pad([lo, hi], frac = 0.06) {
  if (!Number.isFinite(lo)) return [0, 1];
  if (hi - lo < 1e-12) return [lo - 0.5 - Math.abs(lo) * 0.05, hi + 0.5 + Math.abs(hi) * 0.05];
  const d = (hi - lo) * frac;
  return [lo - d, hi + d];
}

// A line plot: series [{name, color, x: [], y: [], dash?, width?, points?}] on labelled axes.
export class LinePlot {
  constructor(canvas, opts = {}) {
    this.canvas = canvas;
    this.opts = { xLabel: "", yLabel: "", equal: false, legend: true, ...opts };
    this.series = [];
    this.bands = []; // horizontal lines [{y, color, label}]
    this._pending = false;
    this._ro = new ResizeObserver(() => this.draw());
    this._ro.observe(canvas);
  }

  setSeries(series) {
    this.series = series;
    this.request();
  }

  setLines(lines) {
    this.bands = lines;
    this.request();
  }

  request() {
    if (this._pending) return;
    this._pending = true;
    requestAnimationFrame(() => {
      this._pending = false;
      this.draw();
    });
  }

  destroy() {
    this._ro.disconnect();
  }

  // Data coordinates of a pixel (CSS px from the canvas' top left), after the last draw.
  invert(px, py) {
    const { xr, yr, m, w, h } = this.view;
    return [
      xr[0] + ((px - m.l) / (w - m.l - m.r)) * (xr[1] - xr[0]),
      yr[0] + ((h - m.b - py) / (h - m.t - m.b)) * (yr[1] - yr[0]),
    ];
  }

  ranges(w, h, m) {
    let xr = this.opts.xRange || pad(extent(this.series, "x"), 0.02);
    let yr = this.opts.yRange || pad(extent(this.series, "y"));
    for (const b of this.bands) {
      if (!this.opts.yRange && Number.isFinite(b.y)) yr = [Math.min(yr[0], b.y), Math.max(yr[1], b.y)];
    }
    if (this.opts.yMin0 && !this.opts.yRange) yr = [0, Math.max(yr[1], 1e-9)];
    if (this.opts.equal) {
      const pw = w - m.l - m.r;
      const ph = h - m.t - m.b;
      const sx = (xr[1] - xr[0]) / pw;
      const sy = (yr[1] - yr[0]) / ph;
      const s = Math.max(sx, sy);
      const cx = (xr[0] + xr[1]) / 2;
      const cy = (yr[0] + yr[1]) / 2;
      xr = [cx - (s * pw) / 2, cx + (s * pw) / 2];
      yr = [cy - (s * ph) / 2, cy + (s * ph) / 2];
    }
    return { xr, yr };
  }

  draw() {
    const { ctx, w, h } = fitCanvas(this.canvas);
    const m = { l: 52, r: 12, t: 10, b: 34 };
    ctx.clearRect(0, 0, w, h);
    const { xr, yr } = this.ranges(w, h, m);
    const X = (v) => m.l + ((v - xr[0]) / (xr[1] - xr[0])) * (w - m.l - m.r);
    const Y = (v) => h - m.b - ((v - yr[0]) / (yr[1] - yr[0])) * (h - m.t - m.b);
    this.view = { xr, yr, m, w, h };
    ctx.font = FONT;
    ctx.lineWidth = 1;
    // grid and ticks
    ctx.fillStyle = TEXT;
    ctx.strokeStyle = GRID;
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (const t of niceTicks(xr[0], xr[1], Math.max(2, Math.floor((w - m.l) / 80)))) {
      const x = X(t);
      ctx.beginPath();
      ctx.moveTo(x, m.t);
      ctx.lineTo(x, h - m.b);
      ctx.stroke();
      ctx.fillText(fmt(t), x, h - m.b + 4);
    }
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (const t of niceTicks(yr[0], yr[1], Math.max(2, Math.floor((h - m.b) / 40)))) {
      const y = Y(t);
      ctx.beginPath();
      ctx.moveTo(m.l, y);
      ctx.lineTo(w - m.r, y);
      ctx.stroke();
      ctx.fillText(fmt(t), m.l - 5, y);
    }
    ctx.strokeStyle = AXIS;
    ctx.strokeRect(m.l, m.t, w - m.l - m.r, h - m.t - m.b);
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    ctx.fillText(this.opts.xLabel, m.l + (w - m.l - m.r) / 2, h - 2);
    ctx.save();
    ctx.translate(11, m.t + (h - m.t - m.b) / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textBaseline = "middle";
    ctx.fillText(this.opts.yLabel, 0, 0);
    ctx.restore();
    // data
    ctx.save();
    ctx.beginPath();
    ctx.rect(m.l, m.t, w - m.l - m.r, h - m.t - m.b);
    ctx.clip();
    for (const b of this.bands) {
      ctx.strokeStyle = b.color || AXIS;
      ctx.setLineDash([4, 4]);
      ctx.beginPath();
      ctx.moveTo(m.l, Y(b.y));
      ctx.lineTo(w - m.r, Y(b.y));
      ctx.stroke();
      ctx.setLineDash([]);
    }
    for (const s of this.series) {
      ctx.strokeStyle = s.color;
      ctx.fillStyle = s.color;
      ctx.lineWidth = s.width || 1.5;
      ctx.setLineDash(s.dash || []);
      if (s.points) {
        for (let i = 0; i < s.x.length; i++) {
          if (Number.isFinite(s.x[i]) && Number.isFinite(s.y[i])) {
            ctx.beginPath();
            ctx.arc(X(s.x[i]), Y(s.y[i]), s.points, 0, 2 * Math.PI);
            ctx.fill();
          }
        }
        continue;
      }
      ctx.beginPath();
      let pen = false;
      for (let i = 0; i < s.x.length; i++) {
        const ok = Number.isFinite(s.x[i]) && Number.isFinite(s.y[i]);
        if (!ok) {
          pen = false;
          continue;
        }
        if (pen) ctx.lineTo(X(s.x[i]), Y(s.y[i]));
        else ctx.moveTo(X(s.x[i]), Y(s.y[i]));
        pen = true;
      }
      ctx.stroke();
    }
    ctx.setLineDash([]);
    ctx.restore();
    if (this.opts.legend) {
      const named = this.series.filter((s) => s.name);
      ctx.textAlign = "left";
      ctx.textBaseline = "middle";
      let x = m.l + 8;
      for (const s of named) {
        ctx.fillStyle = s.color;
        ctx.fillRect(x, m.t + 8, 12, 3);
        ctx.fillStyle = TEXT;
        ctx.fillText(s.name, x + 16, m.t + 9);
        x += 24 + ctx.measureText(s.name).width;
      }
    }
  }
}

// A rolling time plot: push(t, [v0, v1, ...]) keeps the last `windowS` seconds of each series.
export class TimePlot extends LinePlot {
  constructor(canvas, names, opts = {}) {
    super(canvas, { xLabel: "time (s)", ...opts });
    this.windowS = opts.windowS || 20;
    this.maxPoints = opts.maxPoints || 2000;
    this.data = names.map((name, i) => ({
      name,
      color: (opts.colors || COLORS)[i % COLORS.length],
      dash: (opts.dashes || [])[i] || [],
      x: [],
      y: [],
    }));
    this.series = this.data;
  }

  // Times are shown from the first sample this plot received (the loops' clocks have arbitrary
  // origins); a jump backwards (a new stream) restarts the origin.
  push(tAbs, values) {
    if (!Number.isFinite(tAbs)) return;
    if (this.t0 === undefined || tAbs < this.lastAbs) this.t0 = tAbs;
    this.lastAbs = tAbs;
    const t = tAbs - this.t0;
    for (let i = 0; i < this.data.length; i++) {
      const s = this.data[i];
      if (s.x.length && t < s.x[s.x.length - 1]) {
        s.x.length = 0; // time went backwards: a new run or a restarted stream
        s.y.length = 0;
      }
      s.x.push(t);
      s.y.push(values[i]);
      const cut = t - this.windowS;
      let k = 0;
      while (k < s.x.length && s.x[k] < cut) k++;
      if (s.x.length - k > this.maxPoints) k = s.x.length - this.maxPoints;
      if (k > 0) {
        s.x.splice(0, k);
        s.y.splice(0, k);
      }
    }
    this.request();
  }

  clear() {
    this.t0 = undefined;
    for (const s of this.data) {
      s.x.length = 0;
      s.y.length = 0;
    }
    this.request();
  }

  latest(i) {
    const s = this.data[i];
    return s.y.length ? s.y[s.y.length - 1] : NaN;
  }
}

function quantile(sorted, q) {
  const pos = (sorted.length - 1) * q;
  const lo = Math.floor(pos);
  const hi = Math.ceil(pos);
  return sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo);
}

// Box plots (median, quartiles, whiskers at 1.5 IQR) of groups [{name, color, values}].
export class BoxPlot {
  constructor(canvas, opts = {}) {
    this.canvas = canvas;
    this.opts = { yLabel: "", ...opts };
    this.groups = [];
    this._ro = new ResizeObserver(() => this.draw());
    this._ro.observe(canvas);
  }

  setGroups(groups) {
    this.groups = groups;
    this.draw();
  }

  destroy() {
    this._ro.disconnect();
  }

  draw() {
    const { ctx, w, h } = fitCanvas(this.canvas);
    const m = { l: 52, r: 12, t: 10, b: 34 };
    ctx.clearRect(0, 0, w, h);
    ctx.font = FONT;
    const stats = this.groups.map((g) => {
      const v = g.values.filter(Number.isFinite).sort((a, b) => a - b);
      if (!v.length) return null;
      const q1 = quantile(v, 0.25);
      const q3 = quantile(v, 0.75);
      const iqr = q3 - q1;
      const lo = v.find((x) => x >= q1 - 1.5 * iqr);
      const hi = [...v].reverse().find((x) => x <= q3 + 1.5 * iqr);
      const out = v.filter((x) => x < lo || x > hi);
      return { q1, q3, med: quantile(v, 0.5), lo, hi, out };
    });
    let top = 0;
    for (const s of stats) if (s) top = Math.max(top, s.hi, ...s.out);
    const yr = [0, top > 0 ? top * 1.08 : 1];
    const Y = (v) => h - m.b - ((v - yr[0]) / (yr[1] - yr[0])) * (h - m.t - m.b);
    ctx.strokeStyle = GRID;
    ctx.fillStyle = TEXT;
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (const t of niceTicks(yr[0], yr[1], 5)) {
      ctx.beginPath();
      ctx.moveTo(m.l, Y(t));
      ctx.lineTo(w - m.r, Y(t));
      ctx.stroke();
      ctx.fillText(fmt(t), m.l - 5, Y(t));
    }
    ctx.strokeStyle = AXIS;
    ctx.strokeRect(m.l, m.t, w - m.l - m.r, h - m.t - m.b);
    ctx.save();
    ctx.translate(11, m.t + (h - m.t - m.b) / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.fillText(this.opts.yLabel, 0, 0);
    ctx.restore();
    const n = this.groups.length || 1;
    const slot = (w - m.l - m.r) / n;
    this.groups.forEach((g, i) => {
      const s = stats[i];
      const cx = m.l + slot * (i + 0.5);
      const bw = Math.min(60, slot * 0.5);
      ctx.fillStyle = TEXT;
      ctx.textAlign = "center";
      ctx.textBaseline = "top";
      ctx.fillText(g.name, cx, h - m.b + 4);
      if (!s) return;
      ctx.strokeStyle = g.color;
      ctx.fillStyle = `${g.color}33`;
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(cx, Y(s.lo));
      ctx.lineTo(cx, Y(s.q1));
      ctx.moveTo(cx, Y(s.q3));
      ctx.lineTo(cx, Y(s.hi));
      ctx.moveTo(cx - bw / 4, Y(s.lo));
      ctx.lineTo(cx + bw / 4, Y(s.lo));
      ctx.moveTo(cx - bw / 4, Y(s.hi));
      ctx.lineTo(cx + bw / 4, Y(s.hi));
      ctx.stroke();
      ctx.fillRect(cx - bw / 2, Y(s.q3), bw, Y(s.q1) - Y(s.q3));
      ctx.strokeRect(cx - bw / 2, Y(s.q3), bw, Y(s.q1) - Y(s.q3));
      ctx.lineWidth = 2.5;
      ctx.beginPath();
      ctx.moveTo(cx - bw / 2, Y(s.med));
      ctx.lineTo(cx + bw / 2, Y(s.med));
      ctx.stroke();
      ctx.fillStyle = g.color;
      for (const o of s.out.slice(0, 200)) {
        ctx.beginPath();
        ctx.arc(cx, Y(o), 1.8, 0, 2 * Math.PI);
        ctx.fill();
      }
    });
    ctx.lineWidth = 1;
  }
}
