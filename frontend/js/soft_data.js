// The soft arm as the console needs it: segments and their pressure limits, workspace extents,
// shapes and models (GET /api/soft), and /ws/soft state messages read into one shape.

import * as api from "./api.js";

const first = (...vals) => vals.find((v) => v !== undefined && v !== null);

function vec3(v) {
  if (!v) return null;
  if (Array.isArray(v)) return v.length >= 3 ? v.slice(0, 3) : null;
  if (v.x_mm !== undefined) return [v.x_mm, v.y_mm, v.z_mm];
  return null;
}

export async function softInfo() {
  const out = await api.get("/soft");
  const lim = out.limits || out;
  const segs = out.segments || ["C1", "C2"].map((name) => ({ name }));
  const pmin = first(lim.pressure_min_kpa, lim.setpoint_min_kpa);
  const pmax = first(lim.pressure_max_kpa, lim.setpoint_max_kpa);
  const ws = out.workspace || {};
  return {
    segments: segs.map((s, i) => ({
      name: s.name || `C${i + 1}`,
      pmin: first(s.pressure_min_kpa, s.setpoint_min_kpa, pmin),
      pmax: first(s.pressure_max_kpa, s.setpoint_max_kpa, pmax),
    })),
    workspace: {
      x: first(ws.x_mm, ws.x_range_mm),
      y: first(ws.y_mm, ws.y_range_mm),
      z: first(ws.z_mm, ws.z_range_mm),
    },
    shapes: out.shapes || ["rectangle", "triangle", "circle", "helix", "obstacle"],
    models: out.models || ["pure_nn", "hybrid", "closed_loop"],
    tendon_names: out.tendon_names || out.tendons || [],
    raw: out,
  };
}

// One state message of /ws/soft (mm, kPa, s).
export function readSoft(s) {
  const tip = vec3(first(s.tip_mm, s.tip, s.measured_tip_mm, s.pose?.position_mm));
  const target = vec3(first(s.target_mm, s.target_tip_mm, s.target));
  let error = first(s.error_mm, s.tip_error_mm);
  if (error === undefined && tip && target) error = Math.hypot(tip[0] - target[0], tip[1] - target[1], tip[2] - target[2]);
  return {
    t_s: first(s.t_s, s.time_s, s.t),
    pressures: first(s.pressures_kpa, s.pressure_kpa, s.measured_kpa, []),
    setpoints: first(s.setpoints_kpa, s.setpoint_kpa, s.pressure_setpoints_kpa, []),
    tip,
    target,
    error_mm: error,
    tendons: first(s.tendons, s.tendon_commands, s.tendons_mm, null),
    backbone: s.backbone_mm || null,
    model: s.model,
    run_id: first(s.run_id, s.run?.id),
  };
}
