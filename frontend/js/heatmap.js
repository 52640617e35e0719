// Heat maps on a canvas: a colour map, an image of a gridded scalar field (NaN transparent) and a
// colour bar with its unit. Optional log scale for quantities spanning decades (condition number).

// Viridis, 9 stops (matplotlib's, sampled), interpolated linearly.
const STOPS = [
  [68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
  [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37],
];

export function colour(u) {
  const x = Math.min(1, Math.max(0, u)) * (STOPS.length - 1);
  const i = Math.min(STOPS.length - 2, Math.floor(x));
  const f = x - i;
  return STOPS[i].map((c, k) => Math.round(c + (STOPS[i + 1][k] - c) * f));
}

// A scalar map {x: [nx] mm, y: [ny] mm, z: [ny][nx]} rendered once to an offscreen canvas.
export class HeatMap {
  constructor(map, { log = false, range = null } = {}) {
    this.map = map;
    this.log = log;
    const vals = [];
    for (const row of map.z) for (const v of row) if (Number.isFinite(v) && (!log || v > 0)) vals.push(log ? Math.log10(v) : v);
    vals.sort((a, b) => a - b);
    // Robust range: the 1st to 99th percentile, so one hot voxel at a coil face does not wash out the map.
    const q = (p) => vals[Math.min(vals.length - 1, Math.max(0, Math.round(p * (vals.length - 1))))];
    this.lo = range ? range[0] : vals.length ? q(0.01) : 0;
    this.hi = range ? range[1] : vals.length ? q(0.99) : 1;
    if (!(this.hi > this.lo)) this.hi = this.lo + 1;
    const nx = map.x.length;
    const ny = map.y.length;
    const img = new OffscreenCanvas(nx, ny);
    const ctx = img.getContext("2d");
    const data = ctx.createImageData(nx, ny);
    for (let j = 0; j < ny; j++) {
      for (let i = 0; i < nx; i++) {
        const raw = map.z[j][i];
        const v = log ? Math.log10(raw) : raw;
        const k = ((ny - 1 - j) * nx + i) * 4; // row 0 of the image is the top (largest y)
        if (!Number.isFinite(v)) {
          data.data[k + 3] = 0;
          continue;
        }
        const [r, g, b] = colour((v - this.lo) / (this.hi - this.lo));
        data.data[k] = r;
        data.data[k + 1] = g;
        data.data[k + 2] = b;
        data.data[k + 3] = 215;
      }
    }
    ctx.putImageData(data, 0, 0);
    this.image = img;
  }

  // Draw into ctx with a world→pixel transform (mm → px), pixel-aligned to the grid nodes.
  draw(ctx, X, Y) {
    const { x, y } = this.map;
    const dx = x.length > 1 ? (x[x.length - 1] - x[0]) / (x.length - 1) : 1;
    const dy = y.length > 1 ? (y[y.length - 1] - y[0]) / (y.length - 1) : 1;
    const x0 = X(x[0] - dx / 2);
    const x1 = X(x[x.length - 1] + dx / 2);
    const y0 = Y(y[y.length - 1] + dy / 2);
    const y1 = Y(y[0] - dy / 2);
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(this.image, x0, y0, x1 - x0, y1 - y0);
  }

  // A vertical colour bar at (x, y) of size (w, h) with tick labels.
  drawBar(ctx, x, y, w, hgt, label) {
    for (let k = 0; k < hgt; k++) {
      const [r, g, b] = colour(1 - k / hgt);
      ctx.fillStyle = `rgb(${r},${g},${b})`;
      ctx.fillRect(x, y + k, w, 1);
    }
    ctx.strokeStyle = "#8a96a8";
    ctx.strokeRect(x, y, w, hgt);
    ctx.fillStyle = "#c8d1dc";
    ctx.font = "11px ui-monospace, monospace";
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    const show = (v) => {
      const val = this.log ? 10 ** v : v;
      return Math.abs(val) >= 1000 || (Math.abs(val) < 0.01 && val !== 0) ? val.toExponential(1) : val.toPrecision(3);
    };
    for (let k = 0; k <= 4; k++) {
      const v = this.lo + ((this.hi - this.lo) * k) / 4;
      ctx.fillText(show(v), x - 4, y + hgt - (hgt * k) / 4);
    }
    ctx.save();
    ctx.translate(x + w + 12, y + hgt / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.fillText(label, 0, 0);
    ctx.restore();
  }
}
