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
  return { columns, t, target, measured, error_mm: error, axes };
}

export function rms(values) {
  const v = values.filter(Number.isFinite);
  if (!v.length) return NaN;
  return Math.sqrt(v.reduce((s, x) => s + x * x, 0) / v.length);
}
