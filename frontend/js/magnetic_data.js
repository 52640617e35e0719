// The magnetic rig as the console needs it, from the routes the server offers: field models
// (GET /api/magnetic/models), the standard paths (GET /api/magnetic/paths/{name}), the dish and the
// coils' directions (read off a field map: the grid covers the dish, and each coil's field at the
// centre points along its axis), and the live state messages of /ws/magnetic.

import * as api from "./api.js";

const first = (...vals) => vals.find((v) => v !== undefined && v !== null);
const PATHS = ["P1", "P2", "P3", "P4", "P5"];

function pose(obj) {
  if (!obj || obj.x_mm === undefined || obj.x_mm === null) return null;
  return { x: obj.x_mm, y: obj.y_mm, heading_deg: obj.heading_deg };
}

const wrapDeg = (a) => (Number.isFinite(a) ? a - 360 * Math.floor((a + 180) / 360) : a);

function sideOf(bx, by) {
  if (Math.abs(bx) >= Math.abs(by)) return bx >= 0 ? "+x" : "−x";
  return by >= 0 ? "+y" : "−y";
}

export async function magneticInfo() {
  const [models, probe, ...paths] = await Promise.all([
    api.get("/magnetic/models"),
    api.get("/magnetic/maps/field", { query: { pitch_mm: 1 } }),
    ...PATHS.map((p) => api.get(`/magnetic/paths/${p}`, { query: { samples: 400 } })),
  ]);
  const pts = probe.points_mm;
  let radius = 0;
  let centre = 0;
  let best = Infinity;
  pts.forEach((p, i) => {
    const r = Math.hypot(p[0], p[1]);
    radius = Math.max(radius, r);
    if (r < best) {
      best = r;
      centre = i;
    }
  });
  // (The farthest 1 mm grid node lies within a pitch of the rim: the dish radius to < 1 mm.)
  // Schematic coils: on the side their field at the centre points to, just outside the dish.
  const coils = probe.data.b_per_a_mt[centre].map(([bx, by]) => {
    const side = sideOf(bx, by);
    const d = radius + 8;
    const [x, y] = { "+x": [d, 0], "−x": [-d, 0], "+y": [0, d], "−y": [0, -d] }[side];
    return { label: side, x_mm: x, y_mm: y, radius_mm: radius * 0.45, length_mm: radius * 0.5 };
  });
  const pathInfo = {};
  PATHS.forEach((name, i) => {
    pathInfo[name] = {
      preview: paths[i].samples.map((s) => [s.x_mm, s.y_mm]),
      waypoints: paths[i].waypoints.length,
      duration_s: paths[i].duration_s,
    };
  });
  return {
    dish_radius_mm: radius,
    coils,
    models: models.models,
    active_model: models.active,
    path_names: PATHS,
    paths: pathInfo,
  };
}

// Unwrap headings (deg) so consecutive ones differ by at most 180 (the server takes unwrapped
// headings: a jump of 360 would be a full turn of the needle).
export function unwrapDeg(headings) {
  const out = [];
  for (const a of headings) {
    if (!out.length) out.push(a);
    else {
      const prev = out[out.length - 1];
      out.push(prev + wrapDeg(a - prev));
    }
  }
  return out;
}

// A map response (scattered nodes of a square grid over the dish) as a 2D array for a heat map.
export function gridOf(mapOut, values) {
  const pitch = mapOut.pitch_mm;
  const pts = mapOut.points_mm;
  let lo = Infinity;
  let hi = -Infinity;
  for (const p of pts) {
    lo = Math.min(lo, p[0], p[1]);
    hi = Math.max(hi, p[0], p[1]);
  }
  const n = Math.round((hi - lo) / pitch) + 1;
  const axis = Array.from({ length: n }, (_, i) => lo + i * pitch);
  const z = Array.from({ length: n }, () => new Array(n).fill(NaN));
  pts.forEach((p, k) => {
    const i = Math.round((p[0] - lo) / pitch);
    const j = Math.round((p[1] - lo) / pitch);
    const v = values[k];
    z[j][i] = v === null || v === undefined ? NaN : v;
  });
  return { x: axis, y: axis, z };
}

// One state message of /ws/magnetic in the console's shape (mm, deg, A, s).
export function readMagnetic(s) {
  const measured = pose(s.measured);
  const target = pose(s.target);
  if (measured) measured.heading_deg = wrapDeg(measured.heading_deg);
  if (target) target.heading_deg = wrapDeg(target.heading_deg);
  const error = measured && target ? Math.hypot(measured.x - target.x, measured.y - target.y) : NaN;
  return {
    t_s: s.t_s,
    pose: measured,
    target,
    error_mm: error,
    currents_cmd: first(s.currents_cmd_a, []),
    currents_meas: first(s.currents_meas_a, []),
    model: s.model,
    run_id: s.run_id,
    path: s.path,
    progress: s.progress,
    found: s.found,
    fault: s.fault,
    saturated: s.saturated,
    energised: s.energised,
    truth: pose(s.true), // the simulated twin's true pose (null on hardware)
    timing_ms: s.timing_ms || null,
  };
}
