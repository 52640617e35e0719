// The soft arm as the console needs it: segments and their pressure limits, the reachable
// workspace (GET /api/soft/workspace, from the arm's kinematics configuration), shapes and models
// (GET /api/soft), and /ws/soft state messages read into one shape.

import * as api from "./api.js";

const first = (...vals) => vals.find((v) => v !== undefined && v !== null);

function vec3(v) {
  if (!v) return null;
  if (Array.isArray(v)) return v.length >= 3 ? v.slice(0, 3) : null;
  if (v.x_mm !== undefined && v.x_mm !== null) return [v.x_mm, v.y_mm, v.z_mm];
  return null;
}

const SHAPES = ["rectangle", "triangle", "circle", "helix", "obstacle"];

// Segments and pressure limits (from the live state: the pressure loop reports its own limits),
// models, the paper shapes' target points, and the reachable extents the plane views span and
// drawn trajectories are checked against before they are sent.
export async function softInfo() {
  const [models, st, ws, ...shapes] = await Promise.all([
    api.get("/soft/models"),
    api.get("/soft/state"),
    api.get("/soft/workspace"),
    ...SHAPES.map((name) => api.get(`/soft/shapes/${name}`)),
  ]);
  const state = st.state || {};
  const pressure = state.pressure || {};
  const limits = pressure.limits_kpa || [NaN, NaN];
  const n = (pressure.setpoint_kpa || [null, null]).length;
  const shapePoints = {};
  SHAPES.forEach((name, i) => {
    shapePoints[name] = shapes[i].points_mm;
  });
  return {
    segments: Array.from({ length: n }, (_, i) => ({ name: `C${i + 1}`, pmin: limits[0], pmax: limits[1] })),
    workspace: { x: ws.x_mm, y: ws.y_mm, z: ws.z_mm, radial_max: ws.radial_max_mm },
    shapes: SHAPES,
    shapePoints,
    models: models.models,
    initial: {
      setpoints: (pressure.setpoint_kpa || []).map((v) => (v === null ? NaN : v)),
      pressures: (pressure.measured_kpa || []).map((v) => (v === null ? NaN : v)),
    },
  };
}

// A point (x, y, z) mm outside the reachable extents: the reason, else null.
export function outsideWorkspace(ws, p) {
  for (const [k, name] of ["x", "y", "z"].entries()) {
    const [lo, hi] = ws[name];
    if (!(p[k] >= lo && p[k] <= hi)) return `${name} ${p[k].toFixed(1)} mm is outside the reachable ${lo.toFixed(0)}…${hi.toFixed(0)} mm`;
  }
  const r = Math.hypot(p[0], p[1]);
  if (ws.radial_max && r > ws.radial_max) return `${r.toFixed(1)} mm from the arm's axis is beyond its reach (${ws.radial_max.toFixed(0)} mm)`;
  return null;
}

// One state message of /ws/soft (mm, kPa, s).
export function readSoft(s) {
  const tip = vec3(first(s.tip_mm, s.tip, s.measured_tip_mm, s.pose?.position_mm));
  const target = vec3(first(s.target_mm, s.target_tip_mm, s.target));
  let error = first(s.error_mm, s.tip_error_mm);
  if (error === undefined && tip && target) error = Math.hypot(tip[0] - target[0], tip[1] - target[1], tip[2] - target[2]);
  const p = s.pressure && typeof s.pressure === "object" ? s.pressure : {};
  return {
    t_s: first(s.t_s, s.time_s, s.t),
    pressures: first(p.measured_kpa, s.pressures_kpa, s.measured_kpa, []),
    setpoints: first(p.setpoint_kpa, s.setpoints_kpa, s.setpoint_kpa, []),
    limits_kpa: first(p.limits_kpa, null),
    pressure_fault: p.fault || null,
    cc: s.cc || null,
    progress: s.progress,
    tip,
    target,
    error_mm: error,
    tendons: first(s.motors, s.tendons, s.tendon_commands, null),
    backbone: s.backbone_mm || null,
    model: s.model,
    run_id: first(s.run_id, s.run?.id),
  };
}
