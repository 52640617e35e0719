// The magnetic rig as the console needs it: its geometry, models, standard paths and limits
// (GET /api/magnetic), and the live state messages of /ws/magnetic read into one shape.

import * as api from "./api.js";

const first = (...vals) => vals.find((v) => v !== undefined && v !== null);

function pose(obj, prefix = "") {
  if (!obj) return null;
  if (Array.isArray(obj)) return { x: obj[0], y: obj[1], heading_deg: obj[2] };
  const x = first(obj[`${prefix}x_mm`], obj.x_mm);
  if (x === undefined) return null;
  return {
    x,
    y: first(obj[`${prefix}y_mm`], obj.y_mm),
    heading_deg: first(obj[`${prefix}heading_deg`], obj.heading_deg),
    found: obj.found,
  };
}

export async function magneticInfo() {
  const out = await api.get("/magnetic");
  const g = out.geometry || out;
  const lim = out.limits || out;
  const coils = (g.coils || []).map((c, i) => ({
    label: c.label || c.name || ["+x", "+y", "−x", "−y"][i] || `${i}`,
    x_mm: c.x_mm ?? (c.position_mm ? c.position_mm[0] : 0),
    y_mm: c.y_mm ?? (c.position_mm ? c.position_mm[1] : 0),
    radius_mm: c.radius_mm ?? c.outer_radius_mm,
    length_mm: c.length_mm,
  }));
  const paths = {};
  for (const [name, p] of Object.entries(out.paths || {})) paths[name] = Array.isArray(p) ? p : p.waypoints_mm;
  return {
    dish_radius_mm: g.dish_radius_mm,
    reach_radius_mm: first(g.reach_radius_mm, lim.reach_radius_mm, g.dish_radius_mm),
    needle_length_mm: first(g.needle_length_mm, out.agent?.length_mm),
    needle_diameter_mm: first(g.needle_diameter_mm, out.agent?.diameter_mm),
    coils,
    models: out.models || ["dipole", "fea"],
    path_names: Object.keys(paths).length ? Object.keys(paths) : out.path_names || ["P1", "P2", "P3", "P4", "P5"],
    paths,
    current_limit_a: first(lim.current_limit_a, lim.max_current_a, lim.current_a),
    min_speed_mm_s: first(lim.min_speed_mm_s, 0.1),
    max_speed_mm_s: first(lim.max_speed_mm_s, lim.speed_max_mm_s),
    default_speed_mm_s: first(lim.default_speed_mm_s, lim.speed_mm_s),
    raw: out,
  };
}

// One state message of /ws/magnetic in the console's shape (mm, deg, A, s).
const wrapDeg = (a) => (Number.isFinite(a) ? a - 360 * Math.floor((a + 180) / 360) : a);

export function readMagnetic(s) {
  const measured = pose(s.measured) || pose(s.pose) || pose(s, "measured_") || pose(s);
  const target = pose(s.target) || pose(s, "target_");
  let error = first(s.error_mm, s.position_error_mm);
  if (error === undefined && measured && target) error = Math.hypot(measured.x - target.x, measured.y - target.y);
  const cmd = first(s.currents_cmd_a, s.currents_a?.cmd, s.i_cmd_a, []);
  const meas = first(s.currents_meas_a, s.currents_a?.meas, s.i_meas_a, []);
  if (measured) measured.heading_deg = wrapDeg(measured.heading_deg);
  if (target) target.heading_deg = wrapDeg(target.heading_deg);
  return {
    t_s: first(s.t_s, s.time_s, s.t),
    pose: measured,
    target,
    error_mm: error,
    currents_cmd: cmd,
    currents_meas: meas,
    model: s.model,
    run_id: first(s.run_id, s.run?.id),
  };
}
