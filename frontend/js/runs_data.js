// Reading recorded runs: fetch samples (decimated to a display size) and pull out time, target,
// measured position and error whatever the rig's column convention.

import * as api from "./api.js";

const MAX_ROWS = 4000;

export async function fetchRun(id) {
  const meta = await api.get(`/runs/${id}`);
  const every = Math.max(1, Math.ceil((meta.n_samples || 0) / MAX_ROWS));
  const s = await api.get(`/runs/${id}/samples`, { query: { every } });
  return { meta, ...tracks(s.columns, s.samples) };
}

function col(columns, rows, name) {
  const i = columns.indexOf(name);
  if (i < 0) return null;
  return rows.map((r) => (r[i] === null ? NaN : r[i]));
}

// {t, target: {x,y,z}, measured: {x,y,z}, error_mm, axes} in s and mm.
export function tracks(columns, rows) {
  const t0 = rows.length ? rows[0][columns.indexOf("t_s")] : 0;
  const t = (col(columns, rows, "t_s") || rows.map((_, i) => i)).map((v) => v - (t0 || 0));
  const target = {};
  const measured = {};
  const axes = [];
  for (const a of ["x", "y", "z"]) {
    const tg = col(columns, rows, `target_${a}_m`);
    const ms = col(columns, rows, `${a}_m`) || col(columns, rows, `measured_${a}_m`) || col(columns, rows, `tip_${a}_m`);
    if (tg) target[a] = tg.map((v) => v * 1e3);
    if (ms) measured[a] = ms.map((v) => v * 1e3);
    if (tg && ms) axes.push(a);
  }
  let error = col(columns, rows, "error_m");
  if (error) error = error.map((v) => v * 1e3);
  else if (axes.length) {
    error = t.map((_, i) => Math.hypot(...axes.map((a) => measured[a][i] - target[a][i])));
  } else error = t.map(() => NaN);
  let heading = null;
  const hm = col(columns, rows, "heading_rad") || col(columns, rows, "measured_heading_rad");
  const ht = col(columns, rows, "target_heading_rad");
  if (hm && ht) heading = hm.map((v, i) => Math.atan2(Math.sin(v - ht[i]), Math.cos(v - ht[i])));
  return { columns, t, target, measured, error_mm: error, heading_err_rad: heading, axes };
}

function stats(values) {
  const v = values.filter(Number.isFinite);
  if (!v.length) return { rms_mm: null, mean_mm: null, std_mm: null, max_mm: null };
  const mean = v.reduce((a, b) => a + b, 0) / v.length;
  return {
    rms_mm: rms(v),
    mean_mm: mean,
    std_mm: Math.sqrt(v.reduce((a, b) => a + (b - mean) ** 2, 0) / v.length),
    max_mm: Math.max(...v),
  };
}

function interp(grid, t, y) {
  const out = [];
  let k = 0;
  const ts = [];
  const ys = [];
  for (let i = 0; i < t.length; i++) {
    if (Number.isFinite(y[i]) && Number.isFinite(t[i])) {
      ts.push(t[i]);
      ys.push(y[i]);
    }
  }
  for (const g of grid) {
    if (!ts.length) {
      out.push(NaN);
      continue;
    }
    while (k < ts.length - 2 && ts[k + 1] < g) k++;
    if (g <= ts[0]) out.push(ys[0]);
    else if (g >= ts[ts.length - 1]) out.push(ys[ys.length - 1]);
    else {
      const f = (g - ts[k]) / (ts[k + 1] - ts[k] || 1);
      out.push(ys[k] + f * (ys[k + 1] - ys[k]));
    }
  }
  return out;
}

// The comparison of runs computed here from their samples, in the shape of POST /api/runs/compare
// (errors against time since each run's start, resampled over the time all runs share; reduction
// of each run's RMS against the first run's). Used when the server cannot compare the runs.
export function compareLocal(items, points = 500) {
  const rows = items.map((r) => {
    const m = r.meta;
    const h = r.heading_err_rad ? r.heading_err_rad.filter(Number.isFinite) : [];
    return {
      id: m.id, rig: m.rig, model: m.model, path: m.path, outcome: m.outcome,
      n_samples: m.n_samples, duration_s: r.t.length ? r.t[r.t.length - 1] - r.t[0] : 0,
      ...stats(r.error_mm),
      rms_heading_deg: h.length ? (rms(h) * 180) / Math.PI : null,
    };
  });
  const overlap = Math.min(...items.map((r) => (r.t.length ? r.t[r.t.length - 1] : 0)));
  const grid = Array.from({ length: points }, (_, i) => (overlap * i) / (points - 1));
  const aligned = {};
  items.forEach((r) => {
    aligned[String(r.meta.id)] = interp(grid, r.t, r.error_mm);
  });
  const ref = rows[0].rms_mm;
  const reduction = {};
  for (const row of rows) {
    reduction[String(row.id)] = ref === null || ref === 0 || row.rms_mm === null ? null : (100 * (ref - row.rms_mm)) / ref;
  }
  return { reference_id: rows[0].id, runs: rows, aligned: { t_s: grid, error_mm: aligned }, reduction_pct: reduction };
}

export function rms(values) {
  const v = values.filter(Number.isFinite);
  if (!v.length) return NaN;
  return Math.sqrt(v.reduce((s, x) => s + x * x, 0) / v.length);
}
